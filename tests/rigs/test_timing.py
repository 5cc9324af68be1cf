"""Where an ingest spends its time: phases timed across threads, only while asked."""
from __future__ import annotations

import threading

import numpy as np
import pytest

from washlab.rigs.timing import phase, recording_phases


def test_phases_are_recorded_across_threads_only_when_asked():
    def work():
        with phase("work"):
            np.sort(np.random.default_rng(0).normal(size=200_000))
    with recording_phases() as table:
        threads = [threading.Thread(target=work) for _ in range(3)]
        [t.start() for t in threads]
        [t.join() for t in threads]
    assert table["work"]["calls"] == 3 and table["work"]["cpu_s"] > 0
    assert table["work"]["wall_s"] >= table["work"]["cpu_s"] * 0.5
    work()                                         # not recording: nothing is added
    assert table["work"]["calls"] == 3
    with pytest.raises(RuntimeError):
        with recording_phases(), recording_phases():
            pass
