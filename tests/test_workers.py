"""Pool workers end when their parent is killed (`railgun_policy.workers`)."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
pytestmark = pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="reads /proc (Linux)")


def _stat(pid: int) -> list[str] | None:
    try:
        text = Path(f"/proc/{pid}/stat").read_text()
    except (FileNotFoundError, ProcessLookupError):
        return None
    return text[text.rindex(")") + 2:].split()  # fields after "pid (comm)": state, ppid, ...


def _children(pid: int) -> list[int]:
    out = []
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            st = _stat(int(entry.name))
            if st is not None and int(st[1]) == pid and st[0] != "Z":
                out.append(int(entry.name))
    return out


def _running(pid: int) -> bool:
    st = _stat(pid)
    return st is not None and st[0] != "Z"  # a zombie has exited (nobody may reap it in a container)


def _kill_parent_and_wait(cmd: list[str], workers: int, tmp_path: Path, timeout: float = 5.0) -> list[int]:
    """Start ``cmd``, wait for its ``workers`` pool processes, SIGKILL it; return the workers still running
    ``timeout`` seconds later."""
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    parent = subprocess.Popen(cmd, cwd=tmp_path, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.time() + 120
        kids: list[int] = []
        while time.time() < deadline and len(kids) < workers:
            time.sleep(0.1)
            assert parent.poll() is None, "the parent ended before its workers started"
            kids = _children(parent.pid)
        assert len(kids) >= workers
        time.sleep(1.0)  # let the workers take their first tasks
        os.kill(parent.pid, signal.SIGKILL)
        parent.wait()
        end = time.time() + timeout
        while time.time() < end and any(_running(k) for k in kids):
            time.sleep(0.1)
        return [k for k in kids if _running(k)]
    finally:
        if parent.poll() is None:
            parent.kill()
        for k in _children(parent.pid) + (kids if "kids" in locals() else []):
            if _running(k):
                os.kill(k, signal.SIGKILL)


def test_pool_workers_exit_when_the_parent_is_killed(tmp_path):
    code = ("import time; from railgun_policy.workers import worker_pool\n"
            "with worker_pool(2) as pool:\n"
            "    futures = [pool.submit(time.sleep, 60) for _ in range(4)]\n"
            "    [f.result() for f in futures]\n")
    assert _kill_parent_and_wait([sys.executable, "-c", code], 2, tmp_path) == []


def test_data_generate_workers_exit_and_stop_writing_when_the_parent_is_killed(tmp_path):
    cmd = [sys.executable, "-c", "import sys; from railgun_policy.cli import main; sys.exit(main())",
           "data", "generate", "--preset", "tiny", "--num-maps", "400", "--workers", "2", "--out", "data"]
    assert _kill_parent_and_wait(cmd, 2, tmp_path) == []
    shards = len(list((tmp_path / "data").glob("map-*.npz")))
    time.sleep(1.0)
    assert len(list((tmp_path / "data").glob("map-*.npz"))) == shards


def test_eval_workers_exit_when_the_parent_is_killed(tmp_path):
    from railgun_env import write_pogema_instances
    from railgun_env.generators import make_instance

    insts = [make_instance("random", num_agents=24, seed=s) for s in range(300)]
    for i in insts:
        i.max_episode_steps, i.set_name = 256, "01-random"
    write_pogema_instances(insts, tmp_path / "01-random.jsonl")
    cmd = [sys.executable, "-c", "import sys; from railgun_policy.cli import main; sys.exit(main())",
           "eval", "--suite", "01-random.jsonl", "--algos", "pibt,greedy", "--workers", "2", "--out", "ev",
           "--no-progress", "--no-report"]
    assert _kill_parent_and_wait(cmd, 2, tmp_path) == []


def _square(x: int) -> int:
    return x * x


def test_pool_workers_fork_after_a_parallel_kernel_ran_here():
    """A process that ran a parallel numba kernel (here the push prices') can still fork pool workers: with GNU
    OpenMP as numba's threading layer the forked worker would be terminated (libgomp is not fork-safe)."""
    import numba
    import numpy as np

    from railgun_env import make_instance
    from railgun_env.distance import distance_store
    from railgun_policy.planners.pibt import neighbor_table
    from railgun_policy.planners.push_cost import move_costs_with_push_prices
    from railgun_policy.workers import worker_pool

    inst = make_instance("random", num_agents=16, seed=0, height=12, width=12)
    store, nbr = distance_store(inst.grid.obstacles), neighbor_table(inst.grid.obstacles)
    w = inst.grid.width
    price = np.ones(len(nbr))  # every cell priced: every agent runs the parallel kernel
    costs = move_costs_with_push_prices(store, nbr, price, inst.goals[:, 0] * w + inst.goals[:, 1],
                                        inst.starts[:, 0] * w + inst.starts[:, 1], np.arange(16), radius=4)
    assert costs.shape == (16, 5)
    assert numba.threading_layer() != "omp"
    with worker_pool(2) as pool:
        assert list(pool.map(_square, range(4))) == [0, 1, 4, 9]
