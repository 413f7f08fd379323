"""Signed, expiring URLs for the one read a page cannot add the token to.

The Rerun viewer fetches a recording by URL (``?url=``), so it cannot send the
bearer token. With a token configured, the run page asks the API for a URL that
carries an HMAC of the run id and an expiry, keyed by a hash of the token.
"""

from __future__ import annotations

import hashlib
import hmac
import time

#: How long a signed recording URL stays valid.
URL_SECONDS = 3600


def _key(token: str) -> bytes:
    return hashlib.sha256(b"ugarl recording url\0" + token.encode()).digest()


def sign(token: str, run_id: int, expires: int) -> str:
    msg = f"recording:{int(run_id)}:{int(expires)}".encode()
    return hmac.new(_key(token), msg, hashlib.sha256).hexdigest()


def signed_query(token: str, run_id: int, now: float | None = None) -> str:
    """``expires=...&sig=...`` for ``GET /api/runs/{run_id}/recording.rrd``."""
    expires = int((time.time() if now is None else now) + URL_SECONDS)
    return f"expires={expires}&sig={sign(token, run_id, expires)}"


def verify(token: str, run_id: int, expires: int, sig: str, now: float | None = None) -> bool:
    """True if ``sig`` signs this run and ``expires`` has not passed (constant time)."""
    if expires < (time.time() if now is None else now):
        return False
    return hmac.compare_digest(sign(token, run_id, expires), sig)
