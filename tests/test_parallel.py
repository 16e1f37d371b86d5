"""The parallel engine (formation_verify.parallel) against a real Dask scheduler and worker processes.

A scheduler and two single-threaded workers are started by the tests on localhost (free ports
chosen by the system, stopped afterwards); ``--workers 2`` starts its own local cluster.  Every
distributed result is compared with the serial one for exact equality, including a run in
which a worker is killed mid-run.  Bad input (axes, backends, unreachable schedulers) exits 2
with one keyed line before anything is computed.
"""
from __future__ import annotations

import json
import os
import signal
import socket
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from helpers import dask_cluster, time_limit

import formation_verify.certification.pipeline as pipeline_mod
import formation_verify.certification.sweep as sweep_mod
import formation_verify.parallel as parallel
from formation_verify import scenarios
from formation_verify.certification import certify_many, load_certificates
from formation_verify.certification.sweep import grid, sweep
from formation_verify.cli import main
from formation_verify.errors import SpecError
from formation_verify.parallel import Backend, ParallelError, Session, guided_batches, map_tasks
from formation_verify.simulation import monte_carlo
from formation_verify.spec import load_spec, paper_spec

ROOT = Path(__file__).resolve().parents[1]
#: wall-clock bound of one test [s]: worker start-up (imports, derivations) dominates on a loaded machine
LIMIT = 240


def seeded_draw(ctx: int, k: int) -> tuple[int, float]:
    """A pure task: its randomness is seeded from (context, item) only."""
    return k, float(np.random.default_rng([ctx, k]).standard_normal())


def pid_after_a_nap(ctx: None, k: int) -> int:
    """A short task that reports the worker process that ran it."""
    time.sleep(0.02)
    return os.getpid()


def fails_at_three(ctx: None, k: int) -> int:
    if k == 3:
        raise ValueError("item 3 is bad")
    return k


def _axes(nx: int = 3, ny: int = 3):
    return ("c1", grid("0.5", "6", nx, "--x")), ("R2.c2", grid("0.5", "12", ny, "--y"))


@pytest.fixture(scope="module")
def cluster():
    with time_limit(LIMIT), dask_cluster(2, ROOT) as (address, workers):
        yield address, workers


@pytest.fixture(scope="module")
def serial_sweep():
    return sweep(paper_spec("kinematic"), *_axes(), target=1.0, progress=False)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


# -- bad input: exit 2, one keyed line, nothing computed --------------------------------------------
def _forbid_computation(monkeypatch):
    def forbidden(*a, **k):
        raise AssertionError("computed before validating the input")
    monkeypatch.setattr(sweep_mod, "_certify_point", forbidden)
    mc_mod = sys.modules["formation_verify.simulation.monte_carlo"]  # the package attribute is the function
    monkeypatch.setattr(mc_mod, "_fixed_batch", forbidden)
    monkeypatch.setattr(mc_mod, "_adaptive_batch", forbidden)
    monkeypatch.setattr(pipeline_mod, "_certify_item", forbidden)


@pytest.mark.parametrize("argv, key, words", [
    (["sweep", "--x", "c2"], "--x", "expected NAME=LO:HI:N"),
    (["sweep", "--x", "c2=1:12"], "--x", "expected NAME=LO:HI:N"),
    (["sweep", "--x", "c2=12:1:4"], "--x", "expected 0 < LO < HI"),
    (["sweep", "--x", "c9=1:2:3"], "--x", "unknown axis 'c9'"),
    (["sweep", "--y", "R9.c2=1:2:3"], "--y", "robot R9 does not exist"),
    (["sweep", "--x", "R2.c9=1:2:3"], "--x", "'c9' is not a gain"),
    (["sweep", "--x", "a=1:2:3"], "--x", "unknown axis 'a'"),
    (["sweep", "--w0", "a*sin(t)", "--x", "c1=1:2:2", "--y", "c2=1:2:2"], "--w0", ""),
    (["sweep", "--w0", "b*sin(t)", "--x", "a=1:2:2", "--y", "c2=1:2:2"], "--w0", ""),
    (["sweep", "--x", "c2=1:2:2", "--y", "R3.c2=1:2:2"], "--y", "overlaps"),
    (["sweep", "--workers", "0"], "--workers", "expected an integer in 1.."),
    (["sweep", "--scheduler", "no address"], "--scheduler", "expected an address"),
    (["sweep", "--scheduler", "tcp://127.0.0.1:99999"], "--scheduler", "not in 1..65535"),
    (["sweep", "--workers", "2", "--scheduler", "tcp://127.0.0.1:8786"], "--workers", "not both"),
    (["simulate", "--monte-carlo", "0"], "--monte-carlo", "positive"),
    (["simulate", "--workers", "2"], "--workers", "--monte-carlo N"),
    (["simulate", "--monte-carlo", "3", "--workers", "0"], "--workers", "expected an integer"),
    (["simulate", "--monte-carlo", "3", "--scheduler", "tcp://x"], "--scheduler", "expected an address"),
])
def test_bad_input_exits_2_with_one_keyed_line_before_computing(argv, key, words, tmp_path, capsys, monkeypatch):
    _forbid_computation(monkeypatch)
    with time_limit(60):
        rc = main(argv + ["--out", str(tmp_path / "out")])
    err = capsys.readouterr().err
    assert rc == 2, err
    assert err.startswith(f"formation-verify: error: {key}: ") and err.count("\n") == 1 and words in err
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("argv, key, words", [
    (["--workers", "0"], "--workers", "expected an integer in 1.."),
    (["--scheduler", "no address"], "--scheduler", "expected an address"),
    (["--workers", "2", "--scheduler", "tcp://127.0.0.1:8786"], "--workers", "not both"),
])
def test_certify_backend_bad_input_exits_2_before_computing(argv, key, words, tmp_path, capsys, monkeypatch):
    _forbid_computation(monkeypatch)
    with time_limit(60):
        rc = main(["certify", "--json", str(tmp_path / "c.json"), *argv])
    err = capsys.readouterr().err
    assert rc == 2 and err.startswith(f"formation-verify: error: {key}: ") and err.count("\n") == 1 and words in err
    assert not (tmp_path / "c.json").exists()


def test_unreachable_scheduler_is_bad_input_within_the_connect_timeout(tmp_path, capsys, monkeypatch):
    _forbid_computation(monkeypatch)
    monkeypatch.setattr(parallel, "CONNECT_TIMEOUT", 2.0)
    address = f"tcp://127.0.0.1:{_free_port()}"  # nothing listens there
    start = time.monotonic()
    with time_limit(60):
        rc = main(["sweep", "--x", "c1=1:2:2", "--y", "c2=1:2:2", "--scheduler", address, "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err
    assert rc == 2 and err.startswith(f"formation-verify: error: --scheduler: cannot connect to {address}")
    assert err.count("\n") == 1 and time.monotonic() - start < 30


def test_backend_validation():
    assert Backend().serial and Backend().describe() == "serial"
    assert Backend(workers=2).describe() == "2 local workers"
    assert Backend(scheduler=" 127.0.0.1:8786 ").scheduler == "127.0.0.1:8786"
    for bad in (dict(workers=0), dict(workers=-1), dict(workers=True), dict(workers=2.0), dict(scheduler="tcp://h"),
                dict(scheduler="http://h:1"), dict(scheduler=5), dict(workers=1, scheduler="h:1")):
        with pytest.raises(SpecError):
            Backend(**bad)
    with pytest.raises(SpecError, match="batch"):
        map_tasks(seeded_draw, [1], batch=0)
    with pytest.raises(SpecError, match="max_batch"):
        map_tasks(seeded_draw, [1], max_batch=0)


def test_guided_batches_shrink_to_the_smallest_and_cover_every_item():
    for n, threads, lo, hi in ((1600, 2, 4, 32), (23, 2, 1, 6), (5, 8, 1, 4), (1, 1, 3, 3), (0, 2, 1, 4)):
        sizes = guided_batches(n, threads, lo, hi)
        assert sum(sizes) == n and all(0 < s <= hi for s in sizes)
        assert all(s >= lo for s in sizes[:-1]) and sizes == sorted(sizes, reverse=True)
    sizes = guided_batches(1600, 2, 4, 32)
    assert sizes[0] == 32 and sizes[-2:] == [4, 3] and len(sizes) < 1600 // 16  # few tasks, small last ones


# -- the engine on a real scheduler with two worker processes ---------------------------------------
def test_map_tasks_on_a_scheduler_equals_serial_in_input_order(cluster):
    address, _ = cluster
    items = list(range(23))
    serial = map_tasks(seeded_draw, items, context=7, progress=False)
    assert [k for k, _ in serial] == items and len({v for _, v in serial}) == len(items)
    seen = []
    with time_limit(LIMIT):
        for batch, max_batch in ((1, None), (5, None), (1, 6)):
            dist = map_tasks(seeded_draw, items, context=7, backend=Backend(scheduler=address), batch=batch,
                             max_batch=max_batch, progress=False, on_result=lambda k, r: seen.append(k))
            assert dist == serial
    assert sorted(seen) == sorted(items * 3)  # every item reported once per run
    assert map_tasks(seeded_draw, items, context=8, progress=False) != serial  # the context matters


def test_certify_many_on_a_scheduler_equals_serial(cluster, tmp_path, capsys):
    """Several set-ups, one per task: the certificates are the serial ones, in input order (no search: a
    time-bounded search differs between any two runs); the CLI with two CONFIGs on the scheduler likewise."""
    address, _ = cluster
    specs = [paper_spec("dynamic"), paper_spec("kinematic")]
    serial = certify_many(specs, search=0)
    with time_limit(LIMIT):
        dist = certify_many(specs, search=0, backend=Backend(scheduler=address))
    assert [c.model for c in dist] == ["dynamic", "kinematic"]
    assert [c.to_json() for c in dist] == [c.to_json() for c in serial]
    one, two = tmp_path / "a.toml", tmp_path / "b.toml"
    assert main(["init", str(one)]) == 0
    two.write_text(one.read_text().replace("c2 = 5 ", "c2 = 7 "))
    capsys.readouterr()
    with time_limit(LIMIT):
        assert main(["certify", str(one), str(two), "--search", "0", "--scheduler", address,
                     "--json", str(tmp_path / "two.json")]) == 0
    text = capsys.readouterr().out
    assert text.index(f"# {one}") < text.index(f"# {two}") and "2 certificate(s)" in text
    certs = load_certificates(tmp_path / "two.json")
    assert [c.closed_loop_rate for c in certs] == [c.closed_loop_rate for c in certify_many(
        [load_spec(one), load_spec(two)], search=0)]
    assert certs[0].closed_loop_rate != certs[1].closed_loop_rate  # the two files differ: the test can fail
    assert main(["check", str(tmp_path / "two.json")]) == 0


def test_short_tasks_sharing_a_context_run_on_every_worker(cluster):
    """The batches depend on the context task; they must still go to both workers (the context's key is in a
    task group of its own: in the batches' group the scheduler placed every batch where the context was)."""
    address, _ = cluster
    with time_limit(LIMIT):
        pids = map_tasks(pid_after_a_nap, list(range(40)), backend=Backend(scheduler=address), progress=False)
    assert len(set(pids)) == 2


def test_a_task_error_is_raised_here(cluster):
    address, _ = cluster
    with time_limit(LIMIT), pytest.raises(ValueError, match="item 3 is bad"):
        map_tasks(fails_at_three, list(range(6)), backend=Backend(scheduler=address), progress=False)


def test_sweep_on_a_scheduler_equals_serial(cluster, serial_sweep):
    address, _ = cluster
    with time_limit(LIMIT):
        dist = sweep(paper_spec("kinematic"), *_axes(), target=1.0, backend=Backend(scheduler=address), progress=False)
    assert dist.points == serial_sweep.points and dist.backend == f"scheduler {address}"
    assert serial_sweep.count_at_least(1.0) > 0 and np.any(serial_sweep.rates < 1.0)  # a non-trivial region
    assert len({p.rate for row in serial_sweep.points for p in row}) > 2  # the grid changes the rate


def _data(folder: Path) -> tuple[dict, str]:
    d = json.loads((folder / "sweep.json").read_text())
    for k in ("backend", "wall_time"):
        d.pop(k)
    return d, (folder / "sweep.csv").read_text()


def test_sweep_cli_scheduler_and_local_workers_give_the_serial_data(cluster, tmp_path, capsys):
    address, _ = cluster
    args = ["sweep", "--x", "c1=0.5:6:3", "--y", "R2.c2=0.5:12:3", "--target", "1", "--quiet"]
    with time_limit(LIMIT):
        assert main(args + ["--out", str(tmp_path / "serial")]) == 0
        assert main(args + ["--out", str(tmp_path / "sched"), "--scheduler", address]) == 0
        assert main(args + ["--out", str(tmp_path / "local"), "--workers", "2"]) == 0
    out = capsys.readouterr()
    assert out.err == ""  # no progress bar when not a terminal / --quiet, no Dask log noise
    lines = out.out.splitlines()
    assert "serial" in lines[0] and f"scheduler {address}" in lines[1] and "2 local workers" in lines[2]
    assert all("certified region (rate >= 1)" in ln and "max " in ln for ln in lines)
    serial = _data(tmp_path / "serial")
    assert _data(tmp_path / "sched") == serial and _data(tmp_path / "local") == serial
    d, text = serial
    assert d["region"]["count"] == sum(p["in_region"] for p in d["points"]) > 0
    assert text.splitlines()[0].startswith("c1,R2.c2,") and len(text.splitlines()) == 1 + 9
    assert (tmp_path / "serial" / "sweep.png").read_bytes()[:4] == b"\x89PNG"


def test_monte_carlo_on_a_scheduler_equals_serial_whatever_the_batches(cluster, tmp_path, capsys):
    address, _ = cluster
    sc = scenarios.paper("kinematic").with_options(duration=5.0, switches=())
    with time_limit(LIMIT):
        serial = monte_carlo(sc, 11, seed=3, progress=False)
        dist = monte_carlo(sc, 11, seed=3, batch=4, backend=Backend(scheduler=address), progress=False)
        with Session(Backend(scheduler=address)) as session:  # an open session (warm workers), as sweep takes
            again = monte_carlo(sc, 11, seed=3, batch=3, backend=session, progress=False)
    for name in ("t", "initial_poses", "errors", "commands", "velocities", "final_states", "formation_time",
                 "peak_errors"):
        np.testing.assert_array_equal(getattr(dist, name), getattr(serial, name), err_msg=name)
        np.testing.assert_array_equal(getattr(again, name), getattr(serial, name), err_msg=name)
    assert not np.array_equal(serial.errors[0], serial.errors[1])  # the samples differ
    with time_limit(LIMIT):
        assert main(["simulate", "--duration", "5", "--monte-carlo", "11", "--seed", "3", "--scheduler", address,
                     "--out", str(tmp_path / "mc"), "--quiet"]) == 0
    assert "11 samples (seed 3)" in capsys.readouterr().out
    with np.load(tmp_path / "mc" / "monte_carlo.npz") as f:
        np.testing.assert_array_equal(f["errors"], serial.errors)
    summary = json.loads((tmp_path / "mc" / "monte_carlo.json").read_text())
    assert summary["samples"] == 11 and summary["reached"] == int(serial.reached.sum())
    assert len((tmp_path / "mc" / "monte_carlo.csv").read_text().splitlines()) == 12


def test_a_worker_killed_mid_run_loses_and_duplicates_nothing(serial_sweep, monkeypatch):
    from distributed import Client

    monkeypatch.setattr(sweep_mod, "SWEEP_BATCH", 1)  # one task per point: many in flight, another partition

    with time_limit(LIMIT), dask_cluster(2, ROOT) as (address, workers):
        by_name = {f"w{k}": p for k, p in enumerate(workers)}
        killed: list[tuple[str, int, int]] = []
        arrived: list[int] = []
        with Client(address, timeout=30, set_as_default=False) as monitor:
            def kill_a_busy_worker(index, point):
                arrived.append(index)
                if killed:
                    return
                info = monitor.scheduler_info()["workers"]
                busy = {a: keys for a, keys in monitor.processing().items() if keys}
                if not busy:  # nothing in flight anywhere: kill at the next arrival
                    return
                addr, keys = next(iter(busy.items()))
                name = info[addr]["name"]
                by_name[name].send_signal(signal.SIGKILL)
                by_name[name].wait(timeout=30)
                killed.append((name, len(keys), len(arrived)))

            spec = paper_spec("kinematic")
            dist = sweep(spec, *_axes(), target=1.0, backend=Backend(scheduler=address), progress=False,
                         on_result=kill_a_busy_worker)
    assert killed, "no worker was busy after the first result"
    name, in_flight, when = killed[0]
    assert in_flight >= 1 and when < serial_sweep.size  # killed while it was computing, before the end
    assert dist.points == serial_sweep.points  # nothing lost
    assert sorted(arrived) == list(range(serial_sweep.size))  # nothing duplicated


def slow_identity(ctx: float, k: int) -> int:
    time.sleep(ctx)
    return k


def test_a_cluster_that_lost_all_workers_fails_instead_of_hanging(monkeypatch):
    monkeypatch.setattr(parallel, "NO_WORKER_TIMEOUT", 2.0)
    monkeypatch.setattr(parallel, "WORKER_WAIT_TIMEOUT", 1.0)
    with time_limit(LIMIT), dask_cluster(1, ROOT) as (address, (worker,)):
        def kill(index, result):
            if worker.poll() is None:
                worker.send_signal(signal.SIGKILL)
                worker.wait(timeout=30)
        start = time.monotonic()
        with pytest.raises(ParallelError, match="no worker for 2 s"):
            map_tasks(slow_identity, list(range(6)), context=0.3, backend=Backend(scheduler=address), progress=False,
                      on_result=kill)
        assert time.monotonic() - start < 60
        with pytest.raises(SpecError, match="has no worker"):  # and a new run is refused up front
            map_tasks(slow_identity, [1], context=0.0, backend=Backend(scheduler=address), progress=False)


def test_remember_refuses_a_selection_for_other_data():
    import sympy as sp

    from formation_verify.certification.subsystem import remember, select_certificate
    w0 = sp.Integer(3)
    sel = select_certificate("kinematic", "nominal", {"c1": 2, "c2": 5}, w0)
    assert sel.found
    remember("kinematic", "nominal", {"c1": 2, "c2": 5}, w0, sel)  # its own data: accepted
    for gains, ref in (({"c1": 2, "c2": 6}, w0), ({"c1": 2, "c2": 5}, sp.Integer(4))):
        with pytest.raises(ValueError, match="not for kinematic nominal"):
            remember("kinematic", "nominal", gains, ref, sel)
    with pytest.raises(ValueError):
        remember("kinematic", "heading", {"c1": 2, "c2": 5}, w0, sel)


def test_sweep_selects_each_distinct_subsystem_once(monkeypatch):
    calls = []
    real = sweep_mod.select_certificate
    monkeypatch.setattr(sweep_mod, "select_certificate", lambda *a: calls.append(a[:3]) or real(*a))
    res = sweep(paper_spec("kinematic"), ("c1", grid("1", "2", 3, "--x")), ("c2", grid("1", "2", 4, "--y")),
                progress=False)
    # heading (17b) depends on c1 only, nominal (20) on c2 only (and w0): 3 + 4 problems for 12 points x 5 robots
    assert len(calls) == 7 and res.size == 12
    assert sorted(c[1] for c in calls) == ["heading"] * 3 + ["nominal"] * 4


def test_a_session_runs_only_while_open():
    serial = Session(Backend())
    with serial as s:
        assert map_tasks(seeded_draw, [1, 2], context=0, backend=s) == [seeded_draw(0, 1), seeded_draw(0, 2)]
    with pytest.raises(ParallelError, match="not open"):  # never silently serial
        map_tasks(seeded_draw, [1], backend=Session(Backend(workers=2)))
    with pytest.raises(SpecError, match="backend"):
        map_tasks(seeded_draw, [1], backend="tcp://127.0.0.1:8786")


def test_a_session_started_in_the_background_opens_in_its_with_block_or_closes(cluster):
    """``Session.start()`` opens while the caller works; the with block waits for it; a caller that fails
    before its with block closes it (waiting for the opening); a bad address still fails in the with block."""
    address, _ = cluster
    with time_limit(LIMIT):
        session = Session(Backend(scheduler=address)).start()
        with session as s:
            assert s.client is not None
            assert map_tasks(seeded_draw, [1, 2], context=0, backend=s) == [seeded_draw(0, 1), seeded_draw(0, 2)]
        assert s.client is None
        abandoned = Session(Backend(scheduler=address)).start()
        abandoned.close()
        assert abandoned.client is None and abandoned._opening is None
        with pytest.raises(SpecError, match="--scheduler"):
            with Session(Backend(scheduler=f"tcp://127.0.0.1:{_free_port()}")).start():
                pass
    assert Session(Backend()).start()._opening is None  # serial: nothing to open
