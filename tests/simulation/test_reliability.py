"""Reliability of long sweeps: locks, damaged chunks, repeated kills, memory refusals, determinism."""

import os
import random
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest

import shimmy_jax as sj
from shimmy_jax.simulation.sweep._store import _acquire_lock, _digest, _load_chunk

ROOT = Path(__file__).resolve().parents[2]
SPEEDS = np.linspace(5.0, 60.0, 12)


def _args(out_dir=None, **kw):
    d = dict(params=sj.NLG5Params.defaults().replace(K_psi=20000.0, C_psi=15.0).with_load_rule(),
             speeds=SPEEDS, runway=sj.RoughRunway(), realisations=2, seed=3, t_final=0.5, window=0.25,
             chunk_size=2, out_dir=out_dir, progress=False)
    d.update(kw)
    strategy = d.get("strategy", "fused")
    if strategy in ("fused", "lockstep"):
        d.setdefault("lockstep_block" if strategy == "lockstep" else "block", 2)  # 12 chunks of one block each
    return d


def test_second_sweep_on_same_directory_is_refused(tmp_path):
    out = tmp_path / "c"
    sj.sweep(**_args(out))  # creates the directory and its metadata
    held = _acquire_lock(out)
    try:
        with pytest.raises(sj.ArgumentError, match="another sweep holds its lock"):
            sj.sweep(**_args(out))
    finally:
        held.close()
    sj.sweep(**_args(out))  # the lock is released with its holder


def test_damaged_chunk_is_recomputed_not_read(tmp_path):
    out = tmp_path / "c"
    first = sj.sweep(**_args(out))
    chunks = sorted(out.glob("chunk_*.npz"))
    # Same fields, plausible numbers, stale checksum: must not be read as data.
    with np.load(chunks[1]) as z:
        fake = {k: z[k] for k in z.files}
    fake["amplitude"] = fake["amplitude"] * 0 + 0.123
    np.savez(chunks[1], **fake)
    # A truncated file, as a full disk would leave it.
    chunks[2].write_bytes(chunks[2].read_bytes()[:40])
    with pytest.warns(RuntimeWarning, match="2 chunk file.*damaged"):
        again = sj.sweep(**_args(out))
    np.testing.assert_array_equal(again.amplitude_rad, first.amplitude_rad)
    with np.load(chunks[1]) as z:
        assert np.array_equal(z["sha256"], _digest({k: z[k] for k in z.files if k != "sha256"}))


def test_trajectories_too_large_refused_up_front():
    t0 = time.perf_counter()
    with pytest.raises(sj.ArgumentError, match=r"keep.*estimated .* GiB"):
        sj.sweep(**_args(None, keep=[(0, 0)] * 2_000_000, t_final=3.0, window=1.0))
    assert time.perf_counter() - t0 < 5.0  # refused before any solve


def test_same_seed_same_bits_across_runs():
    a = sj.sweep(**_args())
    b = sj.sweep(**_args())
    np.testing.assert_array_equal(a.amplitude_rad, b.amplitude_rad)
    np.testing.assert_array_equal(a.num_steps, b.num_steps)


_SCRIPT = textwrap.dedent("""
    import sys, numpy as np, shimmy_jax as sj
    p = sj.NLG5Params.defaults().replace(K_psi=20000.0, C_psi=15.0).with_load_rule()
    sj.sweep(p, np.linspace(5.0, 60.0, 12), sj.RoughRunway(), 2, seed=3, t_final=0.5, window=0.25,
             chunk_size=2, block=2, out_dir=sys.argv[1], progress=False)
""")


@pytest.mark.slow
def test_repeated_random_kills_then_resume_equal_uninterrupted(tmp_path):
    """SIGKILL at random moments, several times; every resume continues; the end equals a clean run."""
    out = tmp_path / "c"
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    rng = random.Random(7)
    kills = 0
    for _ in range(4):
        proc = subprocess.Popen([sys.executable, "-c", _SCRIPT, str(out)], env=env, stdout=subprocess.DEVNULL,
                                stderr=subprocess.DEVNULL)
        # Wait until the process has started writing (or finished), then kill at a random moment.
        n0 = len(list(out.glob("chunk_*.npz")))
        deadline = time.monotonic() + 120
        while proc.poll() is None and len(list(out.glob("chunk_*.npz"))) <= n0 and time.monotonic() < deadline:
            time.sleep(0.01)
        time.sleep(rng.uniform(0.0, 0.4))
        if proc.poll() is None:
            proc.send_signal(signal.SIGKILL)
            kills += 1
        proc.wait(timeout=60)
        assert not [p for p in out.glob("chunk_*.npz") if p.stat().st_size == 0]
    assert kills >= 2
    resumed = sj.sweep(**_args(out))
    # Every chunk on disk passes its checksum (a write cut by a kill never lands under a chunk's name).
    for path in out.glob("chunk_*.npz"):
        assert _load_chunk(path, 2) is not None, path.name
    fresh = sj.sweep(**_args(None))
    np.testing.assert_array_equal(resumed.amplitude_rad, fresh.amplitude_rad)
    np.testing.assert_array_equal(resumed.status, fresh.status)


@pytest.mark.slow  # kept out of the default run (under 10 minutes)
def test_vmap_strategy_bit_identical_across_chunk_sizes():
    """Independent lanes (vmap) give the same bits whatever the chunking."""
    runs = {c: sj.sweep(**_args(None, chunk_size=c, strategy="vmap")) for c in (2, 8, 24)}
    for c in (8, 24):
        np.testing.assert_array_equal(runs[c].amplitude_rad, runs[2].amplitude_rad)
        np.testing.assert_array_equal(runs[c].num_steps, runs[2].num_steps)


def test_fused_bit_identical_across_chunk_sizes_and_blocks_of_it():
    """Fused lanes: a chunk of 1, 2 or 3 blocks gives the same bits; lanes never share a step."""
    runs = {c: sj.sweep(**_args(None, chunk_size=c, block=8)) for c in (8, 16, 24)}
    assert runs[8].settings["strategy"] == "fused" and runs[8].settings["block"] == 8
    assert len(np.unique(runs[8].num_steps)) > 12  # every lane its own step sequence
    for c in (16, 24):
        for f in ("amplitude_rad", "smooth_amplitude_rad", "num_steps", "num_rejected", "status", "t_end_s"):
            np.testing.assert_array_equal(getattr(runs[c], f), getattr(runs[8], f))


def test_lockstep_bit_identical_across_chunk_sizes():
    """Lock-step lanes share a step within fixed blocks; a chunk of 1, 2 or 3 blocks gives the same bits."""
    runs = {c: sj.sweep(**_args(None, chunk_size=c, strategy="lockstep", lockstep_block=8)) for c in (8, 16, 24)}
    assert len(np.unique(runs[8].num_steps)) == 3  # three blocks, three step sequences
    for c in (16, 24):
        assert runs[c].settings["chunk_size"] == c
        np.testing.assert_array_equal(runs[c].amplitude_rad, runs[8].amplitude_rad)
        np.testing.assert_array_equal(runs[c].num_steps, runs[8].num_steps)
        np.testing.assert_array_equal(runs[c].status, runs[8].status)


def test_lockstep_default_blocks_bit_identical_across_chunk_sizes():
    """The default: 264 lanes in two blocks of 132, one or two blocks per chunk."""
    kw = dict(speeds=np.linspace(5.0, 60.0, 132), t_final=0.3, window=0.1, strategy="lockstep", lockstep_block=None)
    one, both = sj.sweep(**_args(None, chunk_size=None, **kw)), sj.sweep(**_args(None, chunk_size=1000, **kw))
    assert (one.settings["lockstep_block"], one.settings["chunk_size"], both.settings["chunk_size"]) == (132, 132, 264)
    assert np.all(one.status == 0)
    np.testing.assert_array_equal(both.amplitude_rad, one.amplitude_rad)
    np.testing.assert_array_equal(both.num_steps, one.num_steps)


def test_absurd_run_length_refused_up_front_with_the_estimate(tmp_path, capsys, monkeypatch):
    """t_final = 1e12 s needs 2.5e16 steps per run: refused before anything is compiled or solved."""
    from shimmy_jax.cli import main
    from shimmy_jax.simulation.sweep import _lanes

    def no_solve(*args, **kwargs):
        raise AssertionError("a sweep was started")

    monkeypatch.setattr(_lanes, "run_fused", no_solve)
    with pytest.raises(sj.ArgumentError, match=r"t_final.*2\.5e\+16 solver steps"):
        sj.sweep(**_args(None, t_final=1e12, window=1.0))
    with pytest.raises(sj.ArgumentError, match="max_steps"):
        sj.sweep(**_args(None, max_steps=2**40))
    assert main(["sweep", "--t-final", "1e12", "--n-v", "2", "--v-min", "10", "--v-max", "20", "--no-progress",
                 "--no-cache", "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert "--t-final = 1000000000000.0 is not accepted" in err and "steps per run" in err
    assert not (tmp_path / "o" / "chunks").exists()
