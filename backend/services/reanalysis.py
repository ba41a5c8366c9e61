"""Re-analysis of a stored session: its protocol's ``compute`` applied to the record read back from the database.

The record (``backend.storage.record_store.load_record``) is the same input ``compute`` had when the session
ended (``SessionRunner._results``), so the same analysis gives the same results, bit for bit; a newer
``analysis_version`` of the protocol gives the results of today's analysis of what was recorded.

:func:`reanalyze` is what the API runs in a sandbox worker (``POST /sessions/{id}/reanalyze``): the computation
can be heavy, and it stays out of the web process as ``/gait/analyze`` does.  It is a module-level function of
picklable arguments (the record: numpy arrays and plain data).

What the runner adds to ``compute``'s results in ``SessionRunner._finish`` and how a re-analysis treats it:

- ``partial`` (the session did not complete): a function of the record's state, set again here as there;
- ``loop_timing`` (the realtime loop's lateness) and ``force_governor`` (what the supervisor's governor did):
  measured while the session ran and not in the record, so they are carried over from the previous version;
- ``error`` (results that could not be computed when the session ended): not carried over, since the results
  now computed replace it (a ``compute`` that fails again fails the re-analysis instead).
"""

from __future__ import annotations

from typing import Any, Mapping

from backend.domain.protocols.base import ProtocolDefinition
from backend.domain.protocols.registry import default_registry
from backend.domain.runner.record import RunRecord

#: the blocks the runner adds from what it measured, not from the record (kept from the previous version)
RUNNER_BLOCKS = ("loop_timing", "force_governor")


class NotReanalysable(ValueError):
    """The protocol's results are not yet a function of the record (its ``compute`` returns None)."""


def reanalyze(record: RunRecord, previous: Mapping[str, Any] | None = None,
              definition: ProtocolDefinition[Any] | None = None) -> dict[str, Any]:
    """The results of ``record`` as its protocol's ``compute`` gives them today, as stored (JSON), with the
    runner's blocks of ``previous`` (the version they replace) carried over (see the module docstring).

    ``definition``: the protocol (default: the built-in of ``record.protocol``); passed whole to a sandbox
    worker, it imports only that protocol's module there."""
    if definition is None:
        definition = default_registry().get(record.protocol)
    computed = definition.compute(record)
    if computed is None:
        raise NotReanalysable(f"protocol {record.protocol} cannot be re-analysed yet: its results are given by "
                              f"its run, not computed from the record")
    results: dict[str, Any] = computed.model_dump(mode="json")
    if not record.completed:
        results = {**results, "partial": True}
    for key in RUNNER_BLOCKS:
        if previous is not None and key in previous:
            results[key] = previous[key]
    return results
