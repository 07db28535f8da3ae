"""A battery counted in mAh: drains while the motors spin, charges only on the drone's own pad."""

from __future__ import annotations

from dataclasses import dataclass

from gammawatch.errors import ConfigError


@dataclass(frozen=True, slots=True)
class BatteryConfig:
    capacity_mah: float = 5000.0
    initial_mah: float = 4500.0
    drain_mah_per_s: float = 25.0  # while flying: the paper's K_chg, 100 s from E_max to E_min
    idle_mah_per_s: float = 0.5  # armed on the ground
    charge_mah_per_s: float = 50.0  # landed on its own pad
    cells: int = 4  # voltage: 4.2 V per cell full, 3.5 V empty, linear in charge

    def __post_init__(self) -> None:
        if not self.capacity_mah > 0:
            raise ConfigError(f"battery.capacity_mah must be positive, got {self.capacity_mah}")
        if not 0 <= self.initial_mah <= self.capacity_mah:
            raise ConfigError(
                f"battery.initial_mah must lie in 0..capacity ({self.capacity_mah:g}), got {self.initial_mah}"
            )
        for name in ("drain_mah_per_s", "idle_mah_per_s", "charge_mah_per_s"):
            if not getattr(self, name) >= 0:
                raise ConfigError(f"battery.{name} must be >= 0, got {getattr(self, name)}")
        if self.cells < 1:
            raise ConfigError(f"battery.cells must be >= 1, got {self.cells}")


class Battery:
    def __init__(self, config: BatteryConfig) -> None:
        self.config = config
        self.capacity_mah = config.capacity_mah
        self.remaining_mah = config.initial_mah
        self.current_a = 0.0

    @property
    def consumed_mah(self) -> float:
        return self.capacity_mah - self.remaining_mah

    @property
    def percent(self) -> int:
        return round(100.0 * self.remaining_mah / self.capacity_mah)

    @property
    def voltage(self) -> float:
        per_cell = 3.5 + 0.7 * self.remaining_mah / self.capacity_mah
        return self.config.cells * per_cell

    def step(self, dt: float, flying: bool, armed: bool, on_own_pad: bool) -> None:
        if flying:
            rate = -self.config.drain_mah_per_s
        elif armed:
            rate = -self.config.idle_mah_per_s
        elif on_own_pad:
            rate = self.config.charge_mah_per_s
        else:
            rate = 0.0
        # mAh/s -> A: 1 mAh/s = 3.6 A; charging shows as a negative current, as chargers report it.
        self.current_a = -3.6 * rate
        self.remaining_mah = min(self.capacity_mah, max(0.0, self.remaining_mah + rate * dt))

    def set_capacity(self, capacity_mah: float) -> None:
        """BATT_CAPACITY changed: keep the state of charge, rescale the pack."""
        fraction = self.remaining_mah / self.capacity_mah
        self.capacity_mah = capacity_mah
        self.remaining_mah = fraction * capacity_mah

    def reset(self, percent: float) -> None:
        """MAV_CMD_BATTERY_RESET: the remaining capacity becomes ``percent`` of the pack."""
        self.remaining_mah = self.capacity_mah * min(100.0, max(0.0, percent)) / 100.0
