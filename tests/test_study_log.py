"""How a study run counts its work (``validation.distributed.run_graph``): from the store's log, so a task
whose worker died after its result reached the store, but before its log entry did, counts as computed once
by the run that began it (the Dask test kills a real worker; the window between the two writes is too short
to hit on purpose, so here the log write is dropped as a kill at that moment would drop it)."""
from __future__ import annotations

import pytest

from ibrush.core.store import ContentStore
from validation.distributed import Task, run_graph
from validation.store import Store


def write_result(store, task):
    """A study task: its one object, ``<kind>/<key>.json``."""
    store.put_json(task.kind, task.key, {"value": task.spec["value"]})
    return {}


def _tasks():
    fn = f"{__name__}:write_result"
    a = Task("a" * 16, "fits", "json", fn, {"value": 1})
    b = Task("b" * 16, "fits", "json", fn, {"value": 2})
    cell = Task("c" * 16, "cells", "json", fn, {"value": 3}, deps=(a.key, b.key), is_cell=True)
    return [a, b, cell]


def test_every_task_of_a_run_counts_once(tmp_path):
    stats = run_graph(_tasks(), Store(str(tmp_path)), scheduler="serial", progress=False, log=None)
    assert stats.computed == {"fits": 2, "cells": 1} and stats.cached == {} and stats.repeated == []
    again = run_graph(_tasks(), Store(str(tmp_path)), scheduler="serial", progress=False, log=None)
    assert again.computed == {} and again.cached == {"fits": 2, "cells": 1}


@pytest.mark.parametrize("lost", ["a" * 16, "c" * 16])
def test_a_task_whose_log_entry_died_with_its_worker_counts_as_computed(tmp_path, monkeypatch, lost):
    put_json = ContentStore.put_json

    def killed_before_the_log(self, kind, key, obj):
        if kind.startswith("log/") and not kind.endswith("/begun") and key.startswith(lost):
            return ""  # the worker died here: its result is in the store, its log entry never written
        return put_json(self, kind, key, obj)

    monkeypatch.setattr(ContentStore, "put_json", killed_before_the_log)
    stats = run_graph(_tasks(), Store(str(tmp_path)), scheduler="serial", progress=False, log=None)
    assert stats.computed == {"fits": 2, "cells": 1} and stats.cached == {} and stats.repeated == []
    assert lost not in stats.seconds and len(stats.seconds) == 2  # its compute time went with the worker
    assert stats.total_compute_s == stats.total_compute_s  # the others' times still add up (not NaN)
