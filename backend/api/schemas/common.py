"""Shared pydantic bases and types for request and response bodies.

- :class:`Strict` (request bodies): unknown fields rejected, floats finite (no NaN or Infinity) and never
  subnormal.
- :data:`DbId` (path parameters) and :data:`DB_ID_MAX`: integer ids within the 64-bit signed range of SQLite's
  and PostgreSQL's integer keys, so that a larger id is a 422 instead of an overflow (500) in the database
  driver.
- :data:`UtcDateTime` (response fields): a datetime always written with its UTC offset (``Z``); SQLite gives
  naive values back, which are UTC by construction (every timestamp is written as
  ``datetime.now(timezone.utc)``).
"""

from __future__ import annotations

from datetime import datetime, timezone
from typing import Annotated

from fastapi import Path
from pydantic import AfterValidator, ConfigDict

from backend.domain.protocols.base import FiniteModel

DB_ID_MAX = 2**63 - 1

DbId = Annotated[int, Path(ge=1, le=DB_ID_MAX, description="id (1 to 2^63 - 1)")]


def as_utc(dt: datetime) -> datetime:
    """``dt`` in UTC with its offset; a naive value (SQLite gives them back) is UTC by construction."""
    return dt.replace(tzinfo=timezone.utc) if dt.tzinfo is None else dt.astimezone(timezone.utc)


#: validated to UTC (naive values are UTC), written as RFC 3339 with its offset (``Z``); schema ``date-time``
UtcDateTime = Annotated[datetime, AfterValidator(as_utc)]


class Strict(FiniteModel):
    model_config = ConfigDict(extra="forbid", str_strip_whitespace=True, allow_inf_nan=False)
