"""Running a coroutine from a synchronous test, whatever ran before it in the same pytest process."""

from __future__ import annotations

import asyncio
import concurrent.futures
from typing import Any, Awaitable, Callable, TypeVar

T = TypeVar("T")


def run_async(coro_fn: Callable[[], Awaitable[T]]) -> T:
    """``asyncio.run`` in a thread of its own: Playwright's sync API (the browser tests, session-scoped) leaves an
    event loop running in the main thread, where ``asyncio.run`` refuses to start."""

    async def main() -> Any:
        return await coro_fn()

    with concurrent.futures.ThreadPoolExecutor(1) as pool:
        return pool.submit(lambda: asyncio.run(main())).result()
