"""Where the pipeline reads what a crane holds: the event store, operators' corrections included.

The reach-in rule decides a stand the crane's clips are unsure of by its load
(``workers.pipeline``, ``SitePipeline.loads``). The pipeline's own latest primitive is a poor
witness after a mistake: one false grasp makes every later reach-in of that crane wrong until a
sure clip says otherwise. The store knows better once an operator has resolved the Error that
the mistake raised (``RecoverIdle``, ``RecoverHolding``), so the pipeline asks it first:

- ``StoreLoads``: the embedded mode (the demo), in process: the backend's live projection
  (``backend.projector.LiveProjector``), caught up with the store before it answers.
- ``BackendLoads``: ``forgetrace ingest``: ``GET /api/ingest/cranes`` with the worker's token.
  The backend may not have the pipeline's latest facts yet (batched, or spooled while it is
  away), so its word counts only where its crane state is at least as recent as the
  pipeline's latest fact about that crane. Unreachable or behind, it says nothing, and the
  pipeline's own belief decides.

Both answer None while the crane is in Error (waiting for an operator): the store cannot tell.
"""

from __future__ import annotations

import contextlib
import http.client
import json
import logging
import math
import time
import urllib.error
import urllib.request
from collections.abc import Callable
from dataclasses import dataclass, field
from datetime import datetime
from typing import Protocol, get_args

from backend.domain.state import CraneStatus, ShopState, load_of

log = logging.getLogger(__name__)


class LiveState(Protocol):
    """What ``StoreLoads`` needs of ``backend.projector.LiveProjector``."""

    def catch_up(self, batch: int = 5_000) -> int: ...

    def folded(self) -> tuple[ShopState, int]: ...


@dataclass
class StoreLoads:
    """The store's loads, in process, from its live projection. Appends are synchronous and
    the projection catches up first, so it always has the pipeline's latest fact; the store's
    clock may be moved (the demo's), so the current state answers, whatever instant the
    pipeline is at."""

    live: LiveState

    def holding(self, crane: str, now: datetime, after: datetime | None = None) -> bool | None:
        self.live.catch_up()
        state, _ = self.live.folded()
        return load_of(state.crane(crane).status)


@dataclass
class BackendLoads:
    """The live state's loads, asked of the backend (module docstring). A failed request is
    logged once per outage, not once per question, and the backend is not asked again for
    ``retry_after_s``: the question is asked inside a pipeline step, and each try at a backend
    that is away costs up to ``timeout_s`` of it."""

    base_url: str
    token: str
    timeout_s: float = 2.0
    retry_after_s: float = 30.0
    clock: Callable[[], float] = time.monotonic
    _failing: bool = field(default=False, init=False)
    """Whether the last question went unanswered (an outage is logged when it begins)."""
    _quiet_until: float = field(default=-math.inf, init=False)

    def __repr__(self) -> str:  # never the token
        return f"BackendLoads({self.base_url!r})"

    def holding(self, crane: str, now: datetime, after: datetime | None = None) -> bool | None:
        if self.clock() < self._quiet_until:
            return None  # away a moment ago: the pipeline's own belief decides meanwhile
        url = self.base_url.rstrip("/") + "/api/ingest/cranes"
        request = urllib.request.Request(url, headers={"Authorization": f"Bearer {self.token}"})
        try:
            with urllib.request.urlopen(request, timeout=self.timeout_s) as response:
                answer = json.loads(response.read())
            entry = next((c for c in answer["cranes"] if c["crane"] == crane), None)
        except urllib.error.HTTPError as exc:
            with contextlib.suppress(OSError):
                exc.close()
            self._failed(f"GET {url}: HTTP {exc.code}")
            return None
        except (urllib.error.URLError, OSError, http.client.HTTPException) as exc:
            self._failed(f"GET {url}: {getattr(exc, 'reason', None) or exc}")
            return None
        except (ValueError, KeyError, TypeError) as exc:
            self._failed(f"GET {url}: not a crane list ({exc})")
            return None
        if self._failing:
            log.info("crane loads: the backend answers again")
            self._failing = False
        if entry is None:
            return None
        since = None if entry.get("since") is None else datetime.fromisoformat(entry["since"])
        if after is not None and (since is None or since < after):
            return None  # the backend has not folded the pipeline's latest fact yet
        status = entry.get("state")
        return load_of(status) if status in get_args(CraneStatus) else None

    def _failed(self, why: str) -> None:
        self._quiet_until = self.clock() + self.retry_after_s
        if not self._failing:
            log.warning("crane loads: %s; the pipeline's own belief decides meanwhile", why)
            self._failing = True
