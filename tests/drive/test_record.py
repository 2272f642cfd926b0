"""The data recorder (`bench.drive.record`): hold-out rule, interruption, determinism, frames only
inside the behaviour window, clean labels under noisy driving, recording in a regime (its entry
states, followable or set-point labels; set-point labels are the recorder's of before regimes, bit
for bit), and `make data` / `make train` with REGIME."""

from __future__ import annotations

import hashlib
import json
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from bench.drive import record as rec
from bench.drive.expert import ExpertDriver, followable_speed
from bench.drive.regime import PRESETS_FILE, SpeedLabel, load_regime
from nets.dataset import INPUT_W, dataset_hash, load_dataset, load_datasets
from selector.behaviors import Behavior


def test_holdout_seeds_are_never_sources():
    cfg = rec.RecordConfig(seed=123)
    ids = [rec.source_identity(cfg, i)[0] for i in range(3000)]
    seeds = [int(i.split(":")[1]) for i in ids if i.startswith("random:")]
    assert seeds and max(seeds) < rec.HOLDOUT_SEED_BASE
    assert set(rec.SHIPPED_SOURCES) <= set(ids)
    with pytest.raises(ValueError, match="held out"):
        rec.load_source_layout(f"random:{rec.HOLDOUT_SEED_BASE}")


NOISY = rec.RecordConfig(seed=5, frames_per_behavior=40,
                         noise=replace(rec.NoiseConfig(), steer_probability=1.0, speed_probability=1.0))


@pytest.fixture(scope="module")
def noisy_recording(tmp_path_factory):
    out = tmp_path_factory.mktemp("rec")
    summary = rec.record(NOISY, out, workers=1, progress=False)
    return out, summary


def test_recording_fills_every_behaviour(noisy_recording):
    out, summary = noisy_recording
    assert not summary.interrupted
    data = load_datasets(out)
    assert set(data) == {"follow_lane", "turn_left", "turn_right", "cross_crossing"}
    for name, ds in data.items():
        assert len(ds) >= NOISY.frames_per_behavior
        assert ds.meta["turn_distance"] == NOISY.expert.turn_distance
        assert ds.meta["camera"]["backend"] == "homography" and ds.meta["camera"]["input_width"] == INPUT_W
        assert ds.meta["hash"] == dataset_hash(out / name)
        for e in ds.meta["episodes"]:
            assert not e["layout"].startswith("random:") or int(e["layout"][7:]) < rec.HOLDOUT_SEED_BASE


def _sources(out: Path):
    cache = {}

    def get(index: int):
        if index not in cache:
            src = rec.build_source(NOISY, index)
            cache[index] = (src, ExpertDriver(src.route, NOISY.expert))
        return cache[index]
    return get


def test_frames_only_inside_the_behaviour_window(noisy_recording):
    out, _ = noisy_recording
    source = _sources(out)
    td = NOISY.expert.turn_distance
    for name, ds in load_datasets(out).items():
        behavior = Behavior(ds.meta["behavior_value"])
        for i, e in enumerate(ds.meta["episodes"]):
            src, expert = source(e["source"])
            assert src.layout_id == e["layout"]
            w = expert.windows[e["window"]["index"]]
            assert w.behavior is behavior
            assert (w.s_start, w.s_end) == (e["window"]["s_start"], e["window"]["s_end"])
            s = ds.s[ds.episode == i].astype(float)
            dist = ds.distance_to_next[ds.episode == i].astype(float)
            assert np.all(s >= w.s_start - 1e-5) and np.all(s < w.s_end + 1e-5), (name, i)
            if behavior is Behavior.FOLLOW_LANE:
                # Follow Lane: the next instruction is at least the Turn (or Stop) Distance ahead
                assert np.all(dist >= min(td, NOISY.expert.stop_distance) - 1e-4), (name, i)
            else:
                ins = w.instruction
                before = s < ins.s_start
                assert np.allclose(dist[before], ins.s_start - s[before], atol=1e-4)
                assert np.all(dist[before] <= td + 1e-4)
            assert np.all(np.diff(ds.t[ds.episode == i]) > 0)


def test_labels_are_clean_while_the_executed_commands_were_noisy(noisy_recording):
    out, _ = noisy_recording
    source = _sources(out)
    max_steer = NOISY.expert.max_steer
    tau = NOISY.regime.label_horizon_s
    assert NOISY.regime.speed_label is SpeedLabel.FOLLOWABLE  # the default regime's, robust
    for name, ds in load_datasets(out).items():
        behavior = Behavior(ds.meta["behavior_value"])
        ex = ds.extras
        assert np.abs(ex["steering_executed"] - ds.steering).max() > 0.05, name
        assert np.abs(ex["target_speed_executed"] - ds.target_speed).max() > 0.05, name
        for i, e in enumerate(ds.meta["episodes"]):
            _, expert = source(e["source"])
            steer_pulses, speed_pulses = e["noise"]["steer_pulses"], e["noise"]["speed_pulses"]
            for j in np.nonzero(ds.episode == i)[0]:
                x, y, yaw = ex["x"][j], ex["y"][j], ex["yaw"][j]
                s, v, t = float(ds.s[j]), float(ds.speed[j]), float(ds.t[j])
                # the label: the expert's command recomputed for the recorded state, its speed the
                # set-point clipped to what the car can follow from v within tau
                steer = expert.steering(x, y, yaw, s, v)
                setpoint = NOISY.expert.cruise_speed if behavior is Behavior.FOLLOW_LANE else expert.target_speed(s, v)
                target = min(max(setpoint, v - NOISY.expert.decel * tau), v + NOISY.expert.accel * tau)
                assert target == followable_speed(setpoint, v, NOISY.expert, tau)
                assert ds.steering[j] == pytest.approx(steer, abs=1e-4), (name, i, j)
                assert ds.target_speed[j] == pytest.approx(target, abs=1e-4), (name, i, j)
                if round(t * 20) % 2 == 0:  # a frame at a pilot cycle: executed = label + the noise then
                    noisy = min(max(steer + rec.pulse_value(steer_pulses, t), -max_steer), max_steer)
                    assert ex["steering_executed"][j] == pytest.approx(noisy, abs=1e-4), (name, i, j)
                    speed = max(0.0, target * (1 + rec.pulse_value(speed_pulses, t)))
                    assert ex["target_speed_executed"][j] == pytest.approx(speed, abs=1e-4), (name, i, j)


def _files(folder: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


@pytest.mark.slow
def test_recording_is_deterministic(tmp_path):
    cfg = rec.RecordConfig(seed=11, frames_per_behavior=30, behaviors=("turn_left", "follow_lane"))
    a = rec.record(cfg, tmp_path / "a", workers=1, progress=False)
    b = rec.record(cfg, tmp_path / "b", workers=2, progress=False)
    c = rec.record(replace(cfg, seed=12), tmp_path / "c", workers=1, progress=False)
    assert a.frames == b.frames
    fa, fb = _files(tmp_path / "a"), _files(tmp_path / "b")
    assert fa.keys() == fb.keys() and all(fa[k] == fb[k] for k in fa)  # same seed: same bytes, any workers
    da, dc = load_dataset(tmp_path / "a" / "turn_left"), load_dataset(tmp_path / "c" / "turn_left")
    assert da.images.shape[1:] == dc.images.shape[1:]
    assert dataset_hash(tmp_path / "a") != dataset_hash(tmp_path / "c")
    n = min(len(da), len(dc))
    assert not np.array_equal(da.images[:n], dc.images[:n])


def test_interrupted_recording_keeps_finished_episodes(tmp_path, monkeypatch):
    calls = []
    real = rec.record_source

    def interrupted(cfg, task):
        calls.append(task.index)
        if len(calls) == 2:
            raise KeyboardInterrupt
        return real(cfg, task)

    monkeypatch.setattr(rec, "record_source", interrupted)
    cfg = rec.RecordConfig(seed=3, frames_per_behavior=10_000, behaviors=("turn_right",))
    summary = rec.record(cfg, tmp_path, workers=1, progress=False)
    assert summary.interrupted and summary.frames["turn_right"] > 0
    ds = load_dataset(tmp_path / "turn_right")
    assert len(ds) == summary.frames["turn_right"] and {e["source"] for e in ds.meta["episodes"]} == {0}


def test_cli_help_explains():
    with pytest.raises(SystemExit) as exc:
        rec.main(["--help"])
    assert exc.value.code == 0
    assert rec.main(["--behaviors", "stop", "--no-progress"]) == 2


def test_a_paper_regime_recording_starts_aligned_at_turn_speed_without_noise():
    cfg = rec.RecordConfig(seed=5, regime=load_regime("paper"),
                           noise=replace(rec.NoiseConfig(), steer_probability=1.0, speed_probability=1.0))
    assert (cfg.expert.cruise_speed, cfg.expert.turn_speed, cfg.expert.cross_speed) == (2.3, 1.0, 1.5)
    specs = []
    for index in range(6):
        source = rec.build_source(cfg, index)
        if source is not None:
            specs += rec.plan_episodes(cfg, source, ExpertDriver(source.route, cfg.expert).windows, rec.BEHAVIORS)
    by = {b: [s for s in specs if s.behavior == b] for b in rec.BEHAVIORS}
    assert all(by.values()), {b: len(v) for b, v in by.items()}
    for b in ("turn_left", "turn_right", "cross_crossing"):
        lo, hi = (0.95, 1.05) if b != "cross_crossing" else (1.45, 1.55)
        assert all(lo <= s.start_speed <= hi and s.start_offset == 0 and s.start_heading == 0 for s in by[b])
        assert not any(s.steer_pulses or s.speed_pulses for s in by[b])
    lane = by["follow_lane"]  # Follow Lane as before: spread and noise (every episode here: probability 1)
    assert max(s.start_speed for s in lane) <= 2.5 and all(s.steer_pulses and s.speed_pulses for s in lane)
    assert max(abs(s.start_offset) for s in lane) > 0.01


# The recording of `python -m bench record --frames-per-behavior 50` (seed 0) made with the recorder
# of before regimes (main at c11d5d7): the sha256 of each episode file, and of each behaviour's
# episode entries in meta.json (start states, noise, ends).
BEFORE_REGIMES = {
    "follow_lane": (["a05e12a89ab7264c5053cdda1ce9cf7bbfe7e7e6219f7f075c7ae8d4d919e7a4",
                     "17ac08ce575e4f3606b72b4b1b00bc8bc3cd470a3d7a7797824b288f8c2a14cd",
                     "1491a3bc9807b6faf9e913c515151a44bf722bcca7012bc77d2b2a244fc8db5e"],
                    "285dbb00dca571a4be5a7330762b4d75d3499764c375ce041652280e04691bfa"),
    "turn_left": (["339748c3315426c3ba4a86bc757923f115f15367bfb8192a140a7e4fc547fe38",
                   "3c5174cf7d41e5d89272fd9608dfb4472b00bb73b6fc6f7d12442669dc670d6b"],
                  "6000d028309676025d510c2783a6548ad432bda0ba9798b10c44656e460ab8a1"),
    "turn_right": (["d39bc103c53fedb95c43294379d0312169323257d74e634b8de8743026d56efb",
                    "3e6cc3d662282d33cb5de16754986fe27b521af33947ac34f245de55372fd8e8",
                    "d14ba077c26b290017b57941b5cea29f1a41e98a23ce471adf8c956a08ae46c4"],
                   "52d89b3a019cc142ee0c231be1bdc388bbb09a0505a38c9bd52e90425bf79f1d"),
    "cross_crossing": (["6d13541ace6fc4d2c01be4bf94b30c2ab48f2bfa08a53654b32c022c5e0780cf",
                        "0c4db85294dfb1d29832400da9339828ba0b26274f9111e55b7f9b4c6f698872",
                        "f3026191664d04872fb22098387514c0011747dba612fb57eab1c579902ed6a1",
                        "687af723c59ee1fdea9b8248d5ae09ae468c23a074f52b3ab1a772be2339d7ed"],
                       "8abc94b2c1c9946fb2fe04836e8b005d7944f6d2a0fbcb0cac95b4e20c9dc007"),
}


def _robust_with(tmp_path, name: str, **changes) -> Path:
    text = PRESETS_FILE.read_text().split("\npaper:")[0]
    text = text[text.index("robust:"):].replace("robust:", f"{name}:", 1)
    for old, new in changes.items():
        assert old in text
        text = text.replace(old, new, 1)
    path = tmp_path / f"{name}.yaml"
    path.write_text(text)
    return path


@pytest.mark.slow
def test_a_setpoint_regime_records_what_the_recorder_did_before_regimes(tmp_path):
    regime = _robust_with(tmp_path, "robust_setpoint", **{"speed_label: followable": "speed_label: setpoint"})
    proc = subprocess.run([sys.executable, "-m", "bench", "record", "--regime", str(regime), "--out",
                           str(tmp_path / "data"), "--frames-per-behavior", "50", "--workers", "2", "--no-progress"],
                          cwd=Path(__file__).resolve().parents[2], capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-2000:]
    for behavior, (files, episodes) in BEFORE_REGIMES.items():
        folder = tmp_path / "data" / behavior
        meta = json.loads((folder / "meta.json").read_text())
        assert [e["file"] for e in meta["episodes"]] == [f"ep_{i:05d}.npz" for i in range(len(files))]
        assert [hashlib.sha256((folder / e["file"]).read_bytes()).hexdigest() for e in meta["episodes"]] == files
        assert hashlib.sha256(json.dumps(meta["episodes"], sort_keys=True).encode()).hexdigest() == episodes
        assert meta["regime"]["name"] == "robust_setpoint" and meta["labels"]["speed_label"] == "setpoint"


@pytest.mark.slow
def test_make_data_and_make_train_follow_regime(tmp_path):
    """`make data REGIME=paper` records the paper regime into build/data/paper, `make train
    REGIME=paper` trains from there into nets/weights/paper, with the regime in the manifest (here
    tiny, into tmp_path: DATA and WEIGHTS given, the venv's stamp stood in for by a fresh file)."""
    repo = Path(__file__).resolve().parents[2]
    stamp = tmp_path / "stamp"
    stamp.write_text("")
    make = ["make", "--no-print-directory", "-C", str(repo), f"PY={sys.executable}", f"STAMP={stamp}", "REGIME=paper"]
    dry = subprocess.run([*make, "-n", "data", "train"], capture_output=True, text=True, timeout=60)
    assert dry.returncode == 0, dry.stderr
    assert "-m bench record --regime paper --out build/data/paper" in dry.stdout, dry.stdout
    assert "-m nets.train --data build/data/paper --out nets/weights/paper" in dry.stdout, dry.stdout
    data, weights = tmp_path / "data", tmp_path / "weights"
    for target, extra in (("data", "RECORD_ARGS=--frames-per-behavior 40 --workers 2 --no-progress"),
                          ("train", "TRAIN_ARGS=--epochs 1 --quiet")):
        proc = subprocess.run([*make, target, f"DATA={data}", f"WEIGHTS={weights}", extra], capture_output=True,
                              text=True, timeout=600)
        assert proc.returncode == 0, (target, proc.stdout[-2000:], proc.stderr[-2000:])
    paper = load_regime("paper").to_dict()
    for behavior in rec.BEHAVIORS:
        assert json.loads((data / behavior / "meta.json").read_text())["regime"] == paper
    manifest = json.loads((weights / "manifest.json").read_text())
    assert manifest["regime"] == paper and manifest["training"]["max_epochs"] == 1


def test_the_cli_names_a_bad_regime(tmp_path):
    assert rec.main(["--regime", "fastest", "--no-progress"]) == 2
    bad = _robust_with(tmp_path, "bad", **{"grip: 0.6": "grip: 7"})
    proc = subprocess.run([sys.executable, "-m", "bench", "record", "--regime", str(bad), "--no-progress"],
                          capture_output=True, text=True, timeout=120)
    lines = [line for line in proc.stderr.splitlines() if line.strip() and not line.startswith("pybullet build")]
    assert proc.returncode == 2 and "Traceback" not in proc.stderr and len(lines) == 1, proc.stderr
    assert lines[0].startswith(f"error: --regime: {bad}:") and "bad.grip must be a finite number in (0, 2]" in lines[0]


@pytest.mark.parametrize("flags, named", [
    (["--seed", "-1"], "error: --seed must be a non-negative integer, got -1"),
    (["--workers", "100000"], "error: --workers must be in 1..64, got 100000"),
    (["--workers", "0"], "error: --workers must be in 1..64, got 0"),
])
def test_the_cli_names_a_bad_seed_or_worker_count(flags, named, capsys):
    # --behaviors stop: without the checks the call still ends at once (no recording, no 100000 forks)
    assert rec.main([*flags, "--behaviors", "stop", "--no-progress"]) == 2
    assert capsys.readouterr().err.splitlines() == [named]


def test_the_cli_names_an_out_that_is_a_file(tmp_path, capsys):
    afile = tmp_path / "afile"
    afile.touch()
    assert rec.main(["--out", str(afile), "--frames-per-behavior", "1", "--workers", "1", "--no-progress"]) == 2
    assert capsys.readouterr().err.splitlines() == [f"error: --out: cannot write to {afile}: File exists"]


@pytest.mark.parametrize("flags, folder", [([], "build/data/robust"), (["--regime", "paper"], "build/data/paper")])
def test_the_cli_records_into_the_regimes_own_folder_by_default(flags, folder, monkeypatch, capsys):
    # `record --regime paper` without --out wrote into build/data/robust and replaced robust's data
    seen = {}

    def fake_record(cfg, out, workers=1, progress=True):
        seen["out"] = str(out)
        raise SystemExit(0)

    monkeypatch.setattr(rec, "check_writable", lambda out: None)
    monkeypatch.setattr(rec, "record", fake_record)
    with pytest.raises(SystemExit):
        rec.main([*flags, "--frames-per-behavior", "1", "--workers", "1", "--no-progress"])
    assert seen["out"] == folder
    assert capsys.readouterr().out.rstrip().endswith(f"-> {folder}")


@pytest.mark.parametrize("flags, named", [
    (["--frames-per-behavior", "0"], "error: --frames-per-behavior must be an integer in [1, 1e+07], got 0"),
    (["--behaviors", "turn_left,stop"],
     "error: --behaviors must be among follow_lane, turn_left, turn_right, cross_crossing, got ['turn_left', 'stop']"),
])
def test_the_cli_names_the_flag_of_a_bad_recording_setting(flags, named, capsys):
    # the message named RecordConfig's field (frames_per_behavior, behaviors), not the flag
    assert rec.main([*flags, "--no-progress"]) == 2
    assert capsys.readouterr().err.splitlines() == [named]
