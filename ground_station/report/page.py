"""``index.html``: the mission on one self-contained page (no network, the plots beside it).

Every figure's cell carries ``data-figure`` (its name) and ``data-value`` (the number as
computed), so that a script, or a test, reads the page without parsing its wording.
"""

from __future__ import annotations

import json
from collections.abc import Iterable
from html import escape
from typing import Any

from gammawatch.sitl.mission_figures import certificate_text, drops_text, safety_text

from .plots import PLOTS
from .source import Mission

STYLE = """
body { font: 15px/1.45 system-ui, sans-serif; margin: 2em auto; max-width: 62em; color: #222; }
table { border-collapse: collapse; margin: 0.5em 0 1.5em; }
td, th { border-bottom: 1px solid #ddd; padding: 0.2em 0.8em; text-align: left; vertical-align: top; }
th { background: #f4f4f4; }
figure { margin: 1em 0 2em; } figure img { max-width: 100%; } figcaption { color: #555; }
"""


def _share(x: float | None) -> str:
    return "–" if x is None else f"{100 * x:.1f} %"


def _row(label: str, name: str, value: Any, text: str) -> str:
    data = escape(json.dumps(value), quote=True)
    return f'<tr><th>{escape(label)}</th><td data-figure="{name}" data-value="{data}">{escape(text)}</td></tr>'


def _table(head: Iterable[str], rows: Iterable[Iterable[str]]) -> str:
    """A table of already escaped cells."""
    body = "".join("<tr>" + "".join(f"<td>{cell}</td>" for cell in row) + "</tr>" for row in rows)
    return "<table><tr>" + "".join(f"<th>{escape(h)}</th>" for h in head) + f"</tr>{body}</table>"


def _figures(m: Mission) -> str:
    f = m.figures
    pair = f["min_pair_distance_m"]
    charges = ", ".join(f"{d} {n}" for d, n in m.charges.items())
    drops = drops_text(f["drops_team"], f["drops_station"]).removeprefix("dropped: ")
    rows = [
        _row("duration", "duration_s", round(m.duration, 3), f"{m.duration:.1f} s ({len(m.ticks)} ticks)"),
        _row("ticks", "ticks", len(m.ticks), str(len(m.ticks))),
        _row("J ≥ γ", "share_J_ge_gamma", f["share_J_ge_gamma"], f"{_share(f['share_J_ge_gamma'])} of ticks"),
        _row("certificate in force", "share_in_force", f["share_in_force"],
             f"{_share(f['share_in_force'])} of ticks from the first search on"),
        _row("J ≥ γ while in force", "share_J_ge_gamma_in_force", f["share_J_ge_gamma_in_force"],
             _share(f["share_J_ge_gamma_in_force"])),
        _row("lowest J", "min_J", f["min_J"], f"{f['min_J']:.3f}"),
        _row("closest pair", "min_pair_distance_m", pair, ("–" if pair is None else f"{pair:.3f} m") + f" (d_avd {f['d_avd']:g} m)"),
        _row("breaches of Q", "breaches", f["breaches"],
             f"{f['breaches']}, {f['time_outside_field_s']:g} s outside, at most {f['max_outside_m']:g} m out"),
        _row("seconds outside Q", "time_outside_field_s", f["time_outside_field_s"], f"{f['time_outside_field_s']:g} s"),
        _row("charges per drone", "charges", m.charges, charges or "–"),
        _row("take-offs", "takeoffs", len(f["takeoffs"]), str(len(f["takeoffs"]))),
        _row("lowest battery searching", "min_battery", f["min_battery"], f"{f['min_battery']} (E_min {f['E_min']:g})"),
        _row("messages dropped", "messages_dropped", f["messages_dropped"], drops),
        _row("QP failures", "qp_failures", f["qp_failures"], str(f["qp_failures"])),
        _row("commands", "commands", len(m.commands), str(len(m.commands))),
        _row("events", "events", sum(m.events.values()), ", ".join(f"{k} {n}" for k, n in sorted(m.events.items())) or "–"),
    ]
    return "<table>" + "".join(rows) + "</table>"


def _commands(m: Mission) -> str:
    if not m.commands:
        return "<p>No operator command.</p>"
    rows = []
    for c in m.commands:
        what = c.verb + (f" {c.drone}" if c.drone else "") + (f" γ = {c.gamma:g}" if c.gamma is not None else "")
        acks = "; ".join(
            f"{a['drone']} {'done' if a['ok'] else 'refused'}" + (f": {a['detail']}" if a["detail"] else "") for a in c.acks
        )
        rows.append([f"{c.t:.1f} s", escape(what), escape(c.operator), escape(acks or "no ack")])
    return _table(("t", "command", "operator", "acks"), rows)


def render(m: Mission) -> str:
    plots = "".join(
        f'<figure><img src="{name}" alt="{escape(caption)}"><figcaption>{escape(caption)}</figcaption></figure>'
        for name, (caption, _) in PLOTS.items()
    )
    title = f"Mission report: {m.cfg.mission}, {len(m.cfg.drones)} drones, γ = {m.cfg.search.gamma:g}"
    return (
        f'<!doctype html><html lang="en"><head><meta charset="utf-8"><title>{escape(title)}</title>'
        f"<style>{STYLE}</style></head><body><h1>{escape(title)}</h1>"
        f"<p>From the record <code>{escape(str(m.record.path))}</code>; times count from its first tick.</p>"
        f"<p>{escape(certificate_text(m.cfg, m.figures))}.</p><p>{escape(safety_text(m.figures))}.</p>"
        f"<h2>Figures</h2>{_figures(m)}<h2>Commands and acks</h2>{_commands(m)}<h2>Plots</h2>{plots}</body></html>\n"
    )
