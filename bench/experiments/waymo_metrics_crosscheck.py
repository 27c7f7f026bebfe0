"""Cross-check of `dtnt evaluate`'s Waymo metrics against the official TensorFlow motion-metrics op.

Two interpreters: this project's (dtnt_pipeline, no TensorFlow) and a separate virtual environment with
TensorFlow and the official `waymo-open-dataset` package (not a project dependency), for example

    python3.11 -m venv /work/venvs/waymo-tf
    /work/venvs/waymo-tf/bin/pip install tensorflow-cpu==2.13.0 numpy==1.23.5
    /work/venvs/waymo-tf/bin/pip install --no-deps waymo-open-dataset-tf-2-12-0==1.6.7

Run from the repository root:

    python -m bench.experiments.waymo_metrics_crosscheck --official-python /work/venvs/waymo-tf/bin/python \\
        [--synth 40] [--seed 0] [--out-dir DIR]

It takes the real one-scenario record (shared/real_samples/waymo) and `--synth` generated Waymo scenarios
(their targets relabelled vehicle, pedestrian, cyclist in turn, so each type is compared), preprocesses them,
makes K = 6 predictions per target (the ground truth plus noise growing with time, its
scale varied over candidates and samples; random probabilities), computes the metrics with
`dtnt_pipeline.evaluation.evaluate`, feeds the same predictions
(world frame, the 16 points at 2 Hz, float32) and the raw tracks (all of them, with boxes) to
`py_metrics_ops.motion_metrics` with the challenge config, and prints every figure side by side.
The op outputs minADE, minFDE, miss rate, overlap rate and mAP per (object type, measurement step); it has no
soft mAP output, and this pipeline computes no overlap rate, so those two are not compared.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

STEPS = (5, 9, 15)
TYPES = {1: "vehicle", 2: "pedestrian", 3: "cyclist"}
HORIZONS = {5: "3s", 9: "5s", 15: "8s"}
COMPARED = ("minADE", "minFDE", "MR", "mAP")


# ------------------------------------------------------------------------------------------------ official side


def _official(npz_path: Path, out_path: Path) -> None:
    """Run in the TensorFlow environment: the op on the dumped tensors -> JSON {type: {metric_step: value}}."""
    import tensorflow as tf
    from google.protobuf import text_format
    from waymo_open_dataset.metrics.ops import py_metrics_ops
    from waymo_open_dataset.protos import motion_metrics_pb2

    config = motion_metrics_pb2.MotionMetricsConfig()
    text_format.Parse(
        """
        track_steps_per_second: 10 prediction_steps_per_second: 2 track_history_samples: 10
        track_future_samples: 80 speed_lower_bound: 1.4 speed_upper_bound: 11.0 speed_scale_lower: 0.5
        speed_scale_upper: 1.0
        step_configurations { measurement_step: 5 lateral_miss_threshold: 1.0 longitudinal_miss_threshold: 2.0 }
        step_configurations { measurement_step: 9 lateral_miss_threshold: 1.8 longitudinal_miss_threshold: 3.6 }
        step_configurations { measurement_step: 15 lateral_miss_threshold: 3.0 longitudinal_miss_threshold: 6.0 }
        max_predictions: 6
        """,
        config,
    )
    d = np.load(npz_path)
    outputs = py_metrics_ops.motion_metrics(
        prediction_trajectory=tf.constant(d["pred"], tf.float32),
        prediction_score=tf.constant(d["score"], tf.float32),
        ground_truth_trajectory=tf.constant(d["gt"], tf.float32),
        ground_truth_is_valid=tf.constant(d["gt_valid"], tf.bool),
        prediction_ground_truth_indices=tf.constant(d["pred_gt_index"], tf.int64),
        prediction_ground_truth_indices_mask=tf.constant(d["pred_gt_mask"], tf.bool),
        object_type=tf.constant(d["object_type"], tf.int64),
        scenario_id=tf.constant([str(s) for s in d["scenario_id"]]),
        config=config.SerializeToString(),
    )
    names = ("minADE", "minFDE", "MR", "overlap_rate", "mAP")
    values = [o.numpy().tolist() for o in outputs]
    result: dict[str, dict[str, float]] = {}
    i = 0
    for kind in TYPES.values():  # breakdown order: vehicle, pedestrian, cyclist x steps 5, 9, 15
        result[kind] = {}
        for step in STEPS:
            for name, column in zip(names, values, strict=True):
                result[kind][f"{name}_{HORIZONS[step]}"] = column[i]
            i += 1
    out_path.write_text(json.dumps(result, indent=1))


# ------------------------------------------------------------------------------------------------ project side


def _real_record() -> Path:
    for base in Path(__file__).resolve().parents:
        candidate = base / "shared" / "real_samples" / "waymo" / "motion_data_one_scenario.tfrecord"
        if candidate.is_file():
            return candidate
    raise SystemExit("shared/real_samples/waymo/motion_data_one_scenario.tfrecord not found")


def _relabel_targets(records: list[Path]) -> None:
    """Give the generated targets every object type (vehicle, pedestrian, cyclist in turn, by scenario), in place,
    so that each per-type figure is compared on many objects (synth targets are vehicles)."""
    from dtnt_pipeline.raw import waymo_proto
    from dtnt_pipeline.raw.tfrecord import iter_tfrecord, write_tfrecord

    n = 0
    for path in records:
        payloads = []
        for record in iter_tfrecord(path):
            scenario = waymo_proto.decode_scenario(record.data)
            for required in scenario.tracks_to_predict:
                scenario.tracks[required.track_index].object_type = 1 + n % 3
            n += 1
            payloads.append(waymo_proto.encode_scenario(scenario))
        write_tfrecord(path, payloads)


def _filled(future: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """(T, 2) future with invalid steps interpolated (held at the ends) from the valid ones."""
    t = np.arange(len(valid))
    if not valid.any():
        return np.zeros_like(future)
    return np.stack([np.interp(t, t[valid], future[valid, c]) for c in range(2)], axis=-1)


def _make_predictions(work: Path, path: Path, seed: int) -> None:
    import pyarrow.parquet as pq

    from dtnt_pipeline.evaluation.evaluate import load_ground_truth
    from dtnt_pipeline.schemas.predictions import predictions_table
    from dtnt_pipeline.vectors import to_world
    from dtnt_pipeline.workdir import WorkDir

    gt = load_ground_truth(WorkDir(work).vectors)
    rng = np.random.default_rng(seed)
    ramp = np.linspace(0.0, 1.0, gt.future_m.shape[1])[None, :, None]
    trajectories, probs = [], []
    for b in range(len(gt.sample_ids)):
        base = _filled(gt.future_m[b], gt.valid[b])
        scales = rng.permutation(np.array([1.0, 2.0, 4.0, 8.0, 16.0, 30.0]) * np.exp(rng.normal(0.0, 1.0)))
        local = base[None] + rng.normal(0.0, 1.0, (6, 1, 2)) * scales[:, None, None] * ramp
        trajectories.append(to_world(local, gt.origin_m[b, 0], gt.origin_m[b, 1], gt.theta_rad[b]))
        probs.append(rng.dirichlet(np.ones(6)))
    n = len(trajectories)
    table = predictions_table(list(gt.sample_ids), list(gt.scenario_ids), ["-"] * n, trajectories, probs,
                              [t[:, -1] for t in trajectories], "crosscheck")  # fmt: skip
    pq.write_table(table, path)


def _dump_official_inputs(records: list[Path], predictions: Path, out: Path) -> int:
    """The op's tensors: one batch row per scenario, every raw track as ground truth; returns #targets."""
    import pyarrow.parquet as pq

    from dtnt_pipeline.metrics.waymo_motion import prediction_future_indices
    from dtnt_pipeline.raw import waymo_proto
    from dtnt_pipeline.raw.tfrecord import iter_tfrecord
    from dtnt_pipeline.schemas import predictions as P

    table = pq.read_table(predictions)
    traj = P.padded_trajectories(table.column(P.TRAJECTORIES))[:, :, prediction_future_indices()]
    probs = P.padded_vectors(table.column(P.PROBABILITIES))
    row_of = {sid: i for i, sid in enumerate(table.column(P.SAMPLE_ID).to_pylist())}
    scenarios = [waymo_proto.decode_scenario(r.data) for f in records for r in iter_tfrecord(f)]
    a_max = max(len(s.tracks) for s in scenarios)
    m_max = max(len(s.tracks_to_predict) for s in scenarios)
    b = len(scenarios)
    gt = np.zeros((b, a_max, 91, 7), np.float32)
    gt_valid = np.zeros((b, a_max, 91), bool)
    kinds = np.zeros((b, a_max), np.int64)
    pred = np.zeros((b, m_max, 6, 1, 16, 2), np.float32)
    score = np.zeros((b, m_max, 6), np.float32)
    index = np.zeros((b, m_max, 1), np.int64)
    mask = np.zeros((b, m_max, 1), bool)
    count = 0
    for i, s in enumerate(scenarios):
        for j, track in enumerate(s.tracks):
            kinds[i, j] = track.object_type
            for t, st in enumerate(track.states):
                gt[i, j, t] = (st.center_x, st.center_y, st.length, st.width, st.heading, st.velocity_x,
                               st.velocity_y)  # fmt: skip
                gt_valid[i, j, t] = st.valid
        for m, required in enumerate(s.tracks_to_predict):
            row = row_of.get(f"waymo/{s.scenario_id}/{s.tracks[required.track_index].id}")
            if row is None:
                continue  # skipped by preprocess: not scored on either side
            pred[i, m, :, 0] = traj[row]
            score[i, m] = probs[row]
            index[i, m, 0], mask[i, m, 0] = required.track_index, True
            count += 1
    np.savez(out, pred=pred, score=score, gt=gt, gt_valid=gt_valid, pred_gt_index=index, pred_gt_mask=mask,
             object_type=kinds, scenario_id=np.array([s.scenario_id for s in scenarios]))  # fmt: skip
    return count


def _compare(ours: dict[str, Any], official: dict[str, dict[str, float]]) -> tuple[list[str], float]:
    lines = ["| type | metric | dtnt | official op | abs diff |", "|---|---|---:|---:|---:|"]
    worst = 0.0
    for kind, figures in ours["by_type"].items():
        for step in STEPS:
            for name in COMPARED:
                key = f"{name}_{HORIZONS[step]}"
                mine, theirs = figures[key], official[kind][key]
                diff = abs(mine - theirs)
                worst = max(worst, diff)
                lines.append(f"| {kind} | {key} | {mine:.7f} | {theirs:.7f} | {diff:.1e} |")
        for step in STEPS:
            key = f"overlap_rate_{HORIZONS[step]}"
            lines.append(f"| {kind} | {key} | (not computed) | {official[kind][key]:.7f} | |")
    return lines, worst


def main() -> None:
    """Project side: data, predictions, our metrics, the official op in its own interpreter, the comparison."""
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--official-python", type=Path, help="python of the TensorFlow + waymo-open-dataset venv")
    parser.add_argument("--synth", type=int, default=40, help="generated Waymo scenarios besides the real one")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out-dir", type=Path, default=None)
    parser.add_argument("--official-npz", type=Path, help=argparse.SUPPRESS)
    parser.add_argument("--official-json", type=Path, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.official_npz is not None:
        _official(args.official_npz, args.official_json)
        return
    if args.official_python is None:
        parser.error("--official-python is required")

    from dtnt_pipeline.evaluation.evaluate import evaluate
    from dtnt_pipeline.runner.options import RunOptions
    from dtnt_pipeline.synth.run import SynthConfig, run_synth
    from dtnt_pipeline.vectors.run import PreprocessConfig, run_preprocess
    from dtnt_pipeline.workdir import WorkDir

    out = args.out_dir or Path(tempfile.mkdtemp(prefix="waymo_crosscheck_"))
    out.mkdir(parents=True, exist_ok=True)
    records = [_real_record()]
    if args.synth:
        synth_dir = out / "synth"
        run_synth(SynthConfig(format="waymo", num_scenarios=args.synth, out_dir=str(synth_dir), seed=args.seed,
                              num_futures=2, overwrite=True))  # fmt: skip
        generated = sorted(synth_dir.glob("synthetic.tfrecord-*"))
        _relabel_targets(generated)
        records += generated
    work = out / "work"
    config = PreprocessConfig("waymo", tuple(str(r) for r in records))
    run_preprocess(config, work, RunOptions(progress=False, overwrite=True))
    _make_predictions(work, out / "predictions.parquet", args.seed)
    ours = evaluate(WorkDir(work).vectors, out / "predictions.parquet")["waymo"]
    targets = _dump_official_inputs(records, out / "predictions.parquet", out / "official_inputs.npz")
    done = subprocess.run(
        [str(args.official_python), __file__, "--official-npz", str(out / "official_inputs.npz"),
         "--official-json", str(out / "official.json")],
        capture_output=True, text=True, check=False,
    )  # fmt: skip
    if done.returncode != 0:
        sys.exit(f"the official op failed (exit {done.returncode}):\n{done.stderr[-3000:]}")
    official = json.loads((out / "official.json").read_text())
    lines, worst = _compare(ours, official)
    print(f"{len(records)} records ({args.synth} generated, seed {args.seed}), {targets} targets scored by the op, "
          f"{ours['num_objects']} by dtnt; by type: " + ", ".join(f"{k} {v['num_objects']}" for k, v in
                                                                  ours["by_type"].items()))  # fmt: skip
    print("\n".join(lines))
    print(f"largest absolute difference over the compared figures: {worst:.2e}")
    (out / "dtnt.json").write_text(json.dumps(ours, indent=1))


if __name__ == "__main__":
    main()
