"""A generated run's camera videos through a pipeline, as fast as it goes.

``forgetrace sim evaluate`` scores what the pipeline makes of a run; ``forgetrace train
activity-data --pipeline-clips`` keeps the clips it cuts. Both read the videos the same way:
one ``VideoFileSource`` per camera (the twin's frame times), synchronised at the site's frame
period, every instant stepped through the pipeline, then the pipeline finished (its open
proposals closed and decided).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from pathlib import Path

from workers.file_sources import VideoFileSource
from workers.pipeline import SitePipeline
from workers.synchroniser import Synchroniser


def replay_videos(
    videos: Sequence[Path],
    period_s: float,
    pipeline: SitePipeline,
    progress: Callable[[int, float], None] | None = None,
) -> tuple[float, int]:
    """Every instant of ``videos`` (named by camera id) through ``pipeline``; (wall seconds,
    steps). A video that cannot be read raises ``workers.sources.SourceError``."""
    sources: list[VideoFileSource] = []
    try:
        for video in videos:
            sources.append(VideoFileSource.from_twin(video.stem, video))
        instants = iter(Synchroniser.replay(sources, realtime=False, period_s=period_s))
        began, steps = time.perf_counter(), 0
        while True:
            mark = time.perf_counter()
            instant = next(instants, None)
            decode_s = time.perf_counter() - mark
            if instant is None:
                break
            pipeline.step(instant.time, instant.frames, decode_s=decode_s)
            steps += 1
            if progress is not None:
                progress(steps, steps * period_s)
        pipeline.finish()
        return time.perf_counter() - began, steps
    finally:
        for source in sources:
            source.close()
