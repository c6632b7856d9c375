"""Credentials out of what steptrack echoes: error and log lines, the live status page, ``live.json``.

A stream URL may carry ``user:password@`` (``rtsp://admin:S3cret@cam/stream``) or a
password in its query (``?password=...``, ``&token=...``); :func:`redact` replaces both
with ``***``. Paths that ``Path()`` collapsed (``rtsp:/admin:S3cret@cam``) are handled too.
"""

from __future__ import annotations

import logging
import re

MASK = "***"
_USERINFO = re.compile(r"(?P<head>\b[A-Za-z][A-Za-z0-9+.-]*:/{0,2})(?P<user>[^/@\s:?#]*):[^/@\s]*@")
_QUERY = re.compile(r"(?i)(?P<head>[?&;](?:password|passwd|pass|pwd|token|secret|key|auth|"
                    r"apikey|api_key|access_token)=)[^&;#\s]*")  # fmt: skip


def redact(text: str) -> str:
    """``text`` with every URL's ``user:password@`` and password-like query values as ***."""
    text = _USERINFO.sub(lambda m: f"{m['head']}{MASK}:{MASK}@", str(text))
    return _QUERY.sub(lambda m: f"{m['head']}{MASK}", text)


class RedactFilter(logging.Filter):
    """A handler filter that redacts every record's message (:func:`redact`)."""

    def filter(self, record: logging.LogRecord) -> bool:
        try:
            text = record.getMessage()
        except Exception:  # noqa: BLE001 - a broken record is logging's to report
            return True
        clean = redact(text)
        if clean != text:
            record.msg, record.args = clean, None
        return True


def install_filter() -> tuple[RedactFilter, list[logging.Handler]]:
    """Add a :class:`RedactFilter` to every handler of the root and ``steptrack`` loggers."""
    f = RedactFilter()
    handlers = [*logging.getLogger().handlers, *logging.getLogger("steptrack").handlers]
    for h in handlers:
        h.addFilter(f)
    return f, handlers


def remove_filter(installed: tuple[RedactFilter, list[logging.Handler]]) -> None:
    """Undo :func:`install_filter`."""
    f, handlers = installed
    for h in handlers:
        h.removeFilter(f)
