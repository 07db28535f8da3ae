"""The operators' token: read from ``dashboard.token_file`` at start, compared in constant time.

Without a token file every command is refused; a token file named but missing or empty is a
start-up error, so that a typo never leaves the dashboard silently refusing everything.
"""

from __future__ import annotations

import hmac
from pathlib import Path

from gammawatch.errors import ConfigError


class Token:
    def __init__(self, secret: str | None) -> None:
        self._secret = None if secret is None else secret.encode()

    @classmethod
    def from_file(cls, path: str | None) -> Token:
        if path is None:
            return cls(None)
        try:
            secret = Path(path).read_text().strip()
        except OSError as exc:
            raise ConfigError(f"dashboard.token_file {path!r} cannot be read: {exc.strerror or exc}") from None
        if not secret:
            raise ConfigError(f"dashboard.token_file {path!r} is empty: write the operators' token in it")
        return cls(secret)

    @property
    def enabled(self) -> bool:
        return self._secret is not None

    def accepts(self, authorization: str | None) -> bool:
        """Whether an ``Authorization: Bearer <token>`` header carries the token."""
        if self._secret is None or authorization is None:
            return False
        scheme, _, given = authorization.partition(" ")
        # compare_digest takes as long whatever prefix matches: the token cannot be guessed byte by byte
        return scheme.lower() == "bearer" and hmac.compare_digest(given.strip().encode(), self._secret)
