from mov3d.executor import LocalExecutor, report_progress


def _square(x):
    report_progress(1)
    return x * x


def test_local_executor_results_progress_and_recycling():
    for ex in (LocalExecutor(1), LocalExecutor(2), LocalExecutor(2, recycle_after=1)):
        seen = []
        out = sorted(ex.imap_unordered(_square, iter(range(7)), on_progress=seen.append))
        assert out == [x * x for x in range(7)]
        assert sum(seen) == 7 and all(n >= 1 for n in seen)  # every item reported exactly once, none lost
    seen = []
    list(LocalExecutor(1).imap_unordered(_square, range(3), on_progress=seen.append))
    assert seen == [1, 1, 1]  # in-process: every report arrives
