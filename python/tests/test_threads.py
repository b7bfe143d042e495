"""The GIL is released while the library works: another Python thread keeps running during a `run`."""

import threading
import time

import tg_gpu
from conftest import small_cloud


def test_run_releases_the_gil(cpu_cloud):
    pts, mask = small_cloud()
    done = threading.Event()
    out = {}

    def work():
        out["g"] = cpu_cloud.run(pts, mask=mask)
        done.set()

    t = threading.Thread(target=work)
    ticks = 0
    start = time.perf_counter()
    t.start()
    while not done.is_set():
        # Pure-Python work: runs only while the worker thread does not hold the GIL.
        sum(range(1000))
        ticks += 1
    t.join()
    elapsed = time.perf_counter() - start
    assert len(out["g"]) > 0
    # With the GIL held for the whole run this loop would get at most a switch interval's worth of turns.
    assert elapsed > 0.2 and ticks > 100, (elapsed, ticks)


def test_software_note_printed(capsys):
    ctx = tg_gpu.Context()
    tg_gpu.GraspCloud(ctx)
    out = capsys.readouterr().out
    if ctx.is_software:
        # The default ("auto") runs the CPU reference there and says so, as the CLI does.
        assert "backend: CPU reference (auto:" in out and "software adapter" in out
        assert ctx.info["description"] in out
        tg_gpu.GraspCloud(ctx, backend="gpu")
        out = capsys.readouterr().out
        assert "(software adapter: the network runs far slower than on a GPU;" in out
        assert ctx.info["description"] in out
    else:
        assert out == ""
