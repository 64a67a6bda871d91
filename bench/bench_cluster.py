"""Benchmark: batched weighted k-means on the Argoverse 1 training-split teacher workload.

Synthesises 205,942 scenarios x (10 members x 6 modes) trajectories x 30 steps (3 s at
10 Hz): per scenario a few maneuvers (initial speed, acceleration, yaw rate), each member's
modes drawn from them with member-level jitter plus 5 cm noise per step; scores are a softmax
of logits favouring the likelier maneuvers, weights ``score / members`` as the cluster stage
uses. The workload is written once to a raw file (reused across runs) and read back chunk by
chunk, so the timed part reads its input like the stage does and the peak RSS is that of the
clustering, not of the data set.

Then, in one run:

* ours: :func:`teachers.cluster.kmeans.weighted_kmeans` over the whole workload (default
  ``restarts=10``), ``--workers`` processes with ``--threads`` torch threads each;
* nms: :func:`teachers.cluster.aggregate.endpoint_nms` (MTR's ensembling), same workload;
* sklearn: ``KMeans(n_clusters=J, n_init=10)`` per scenario with ``sample_weight`` on the
  first ``--sample`` scenarios, its time extrapolated to the whole workload.

The inertia ratio is ours / sklearn per scenario on the sample, both evaluated by the same
float64 objective (:func:`teachers.cluster.kmeans.weighted_inertia`), averaged.

Usage::

    .venv/bin/python bench/bench_cluster.py                      # full workload
    .venv/bin/python bench/bench_cluster.py --scenarios 20000 --sample 300
    .venv/bin/python bench/bench_cluster.py --predictions runs/ng/pred   # real predictions
"""

from __future__ import annotations

import argparse
import multiprocessing
import os
import resource
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

CHUNK_WRITE = 8192


def synthesize(rng: np.random.Generator, scenarios: int, members: int, modes: int,
               steps: int, dt_s: float = 0.1) -> tuple[np.ndarray, np.ndarray]:
    """Multi-modal ensemble predictions.

    Returns:
        ``traj_xy_m [S, N*K, T, 2]`` float32 in the agent frame and ``weights [S, N*K]``
        float64 (softmax scores / N; each scenario sums to 1).
    """
    s, n, k, m = scenarios, members, modes, 5
    v0_mps = rng.uniform(1.0, 20.0, (s, 1, 1))
    acc_mps2 = rng.normal(0.0, 1.2, (s, m))
    yaw_rate = rng.normal(0.0, 0.25, (s, m)) * (rng.random((s, m)) < 0.6)
    likely = rng.dirichlet(np.ones(m), s) * (np.arange(m) < rng.integers(1, m + 1, (s, 1)))
    likely /= likely.sum(axis=1, keepdims=True)
    draw = rng.random((s, n, k))
    maneuver = (draw[..., None] > likely.cumsum(axis=1)[:, None, None, :]).sum(-1).clip(
        max=m - 1).reshape(s, -1)
    a = np.take_along_axis(acc_mps2, maneuver, 1).reshape(s, n, k) + rng.normal(0, 0.3,
                                                                                 (s, n, k))
    w = np.take_along_axis(yaw_rate, maneuver, 1).reshape(s, n, k) + rng.normal(0, 0.03,
                                                                                (s, n, k))
    v = v0_mps + rng.normal(0, 0.3, (s, n, k))
    t_s = np.arange(1, steps + 1) * dt_s
    speed = np.maximum(v[..., None] + a[..., None] * t_s, 0.0)
    heading = w[..., None] * t_s
    xy = np.stack([np.cumsum(speed * np.cos(heading) * dt_s, -1),
                   np.cumsum(speed * np.sin(heading) * dt_s, -1)], -1)
    xy += rng.normal(0, 0.05, xy.shape)
    prior = np.take_along_axis(likely, maneuver, 1).reshape(s, n, k)
    logits = rng.normal(0, 1.0, (s, n, k)) + 2.0 * np.log(prior + 1e-3)
    probs = np.exp(logits - logits.max(-1, keepdims=True))
    probs /= probs.sum(-1, keepdims=True)
    return (xy.reshape(s, n * k, steps, 2).astype(np.float32),
            (probs / n).reshape(s, n * k).astype(np.float64))


class Workload:
    """The synthetic workload on disk: raw float32 trajectories and float64 weights."""

    def __init__(self, root: Path, args: argparse.Namespace) -> None:
        key = f"s{args.scenarios}-n{args.members}-k{args.modes}-t{args.steps}-seed{args.seed}"
        self.points = args.members * args.modes
        self.steps = args.steps
        self.scenarios = args.scenarios
        self.traj_path = root / f"bench-cluster-{key}.traj.f32"
        self.weight_path = root / f"bench-cluster-{key}.weights.f64"
        if not (self.traj_path.exists() and self.weight_path.exists()):
            root.mkdir(parents=True, exist_ok=True)
            started = time.perf_counter()
            rng = np.random.default_rng(args.seed)
            with open(self.traj_path, "wb") as traj, open(self.weight_path, "wb") as weight:
                for start in range(0, args.scenarios, CHUNK_WRITE):
                    part = min(CHUNK_WRITE, args.scenarios - start)
                    xy, w = synthesize(rng, part, args.members, args.modes, args.steps)
                    traj.write(xy.tobytes())
                    weight.write(w.tobytes())
            print(f"synthesised the workload in {time.perf_counter() - started:.1f} s -> "
                  f"{self.traj_path}")

    @classmethod
    def from_predictions(cls, root: Path, pred_dir: Path) -> Workload:
        """A real workload: what ``teachers cluster`` would cluster from ``pred_dir``.

        Stacked by :func:`teachers.cluster.stage.read_cluster_inputs` (the stage's reader and
        weighting) and written to raw files keyed by the directory and its manifests.
        """
        import hashlib

        from teachers.cluster.stage import read_cluster_inputs

        digest = hashlib.sha256(str(pred_dir.resolve()).encode())
        for manifest in sorted(pred_dir.glob("*/manifest.json")):
            digest.update(manifest.read_bytes())
        self = cls.__new__(cls)
        key = f"pred-{digest.hexdigest()[:16]}"
        self.traj_path = root / f"bench-cluster-{key}.traj.f32"
        self.weight_path = root / f"bench-cluster-{key}.weights.f64"
        shape_path = root / f"bench-cluster-{key}.shape.npy"
        if not (self.traj_path.exists() and self.weight_path.exists() and shape_path.exists()):
            root.mkdir(parents=True, exist_ok=True)
            count, shape = 0, (0, 0)
            with open(self.traj_path, "wb") as traj, open(self.weight_path, "wb") as weight:
                for _, xy, w in read_cluster_inputs(pred_dir):
                    traj.write(np.ascontiguousarray(xy, np.float32).tobytes())
                    weight.write(np.ascontiguousarray(w, np.float64).tobytes())
                    count, shape = count + len(xy), xy.shape[1:3]
            np.save(shape_path, np.asarray([count, *shape]))
            print(f"stacked {count} scenarios from {pred_dir} -> {self.traj_path}")
        self.scenarios, self.points, self.steps = (int(v) for v in np.load(shape_path))
        return self

    def read(self, start: int, stop: int) -> tuple[np.ndarray, np.ndarray]:
        """Scenarios ``start:stop``: ``[n, P, T, 2]`` float32 and ``[n, P]`` float64."""
        row = self.points * self.steps * 2
        traj = np.fromfile(self.traj_path, np.float32, (stop - start) * row,
                           offset=start * row * 4).reshape(-1, self.points, self.steps, 2)
        weights = np.fromfile(self.weight_path, np.float64, (stop - start) * self.points,
                              offset=start * self.points * 8).reshape(-1, self.points)
        return traj, weights


def peak_rss_mb() -> float:
    """This process's peak resident set in MB (VmHWM).

    Unlike ``ru_maxrss``, VmHWM is not inherited across fork + exec from the parent.
    """
    with open("/proc/self/status") as status:
        for line in status:
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) / 1024
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def _run_part(workload: Workload, start: int, stop: int, args: argparse.Namespace,
              method: str, keep: int) -> dict:
    """Cluster scenarios ``start:stop`` in a fresh process.

    Returns:
        The loop's seconds, the inertia sum and count, the centroids and masks of the
        scenarios with index below ``keep``, and the process's peak RSS (MB).
    """
    import torch

    from teachers.cluster.aggregate import endpoint_nms
    from teachers.cluster.kmeans import weighted_kmeans

    torch.set_num_threads(args.threads)
    total, kept_c, kept_m = 0.0, [], []
    started = time.perf_counter()
    for a in range(start, stop, args.chunk_size):
        traj, weights = workload.read(a, min(a + args.chunk_size, stop))
        if method == "nms":
            res = endpoint_nms(traj, weights, args.J)
        else:
            res = weighted_kmeans(traj, weights, args.J, restarts=args.restarts,
                                  seed=args.seed, batch_size=args.batch_size)
        total += float(res.inertia_m2.sum())
        if a < keep:
            kept_c.append(res.centroids_xy_m[:keep - a])
            kept_m.append(res.mask[:keep - a])
    seconds = time.perf_counter() - started
    return {"seconds": seconds, "inertia": total, "count": stop - start,
            "centroids": np.concatenate(kept_c) if kept_c else None,
            "masks": np.concatenate(kept_m) if kept_m else None,
            "rss_mb": peak_rss_mb()}


def run_ours(workload: Workload, args: argparse.Namespace, method: str
             ) -> tuple[float, float, float, np.ndarray, np.ndarray, float]:
    """The whole workload in ``--workers`` fresh processes (so each method's RSS is its own).

    Returns:
        Seconds (the slowest worker's loop), seconds with process start-up, mean inertia,
        the sample's centroids and masks, and the largest worker peak RSS (MB).
    """
    bounds = np.linspace(0, args.scenarios, args.workers + 1).astype(int)
    started = time.perf_counter()
    spawn = multiprocessing.get_context("spawn")
    with ProcessPoolExecutor(max_workers=args.workers, mp_context=spawn) as pool:
        parts = list(pool.map(_run_part, *zip(*[
            (workload, int(a), int(b), args, method, args.sample)
            for a, b in zip(bounds[:-1], bounds[1:], strict=True)], strict=True)))
    with_startup = time.perf_counter() - started
    inertia = sum(p["inertia"] for p in parts) / sum(p["count"] for p in parts)
    centroids = np.concatenate([p["centroids"] for p in parts if p["centroids"] is not None])
    masks = np.concatenate([p["masks"] for p in parts if p["masks"] is not None])
    return (max(p["seconds"] for p in parts), with_startup, inertia, centroids[:args.sample],
            masks[:args.sample], max(p["rss_mb"] for p in parts))


def run_sklearn(workload: Workload, args: argparse.Namespace
                ) -> tuple[float, np.ndarray, float]:
    """Per-scenario sklearn KMeans on the sample; returns seconds, centroids, peak RSS MB."""
    from sklearn.cluster import KMeans

    traj, weights = workload.read(0, args.sample)
    centroids = np.zeros((args.sample, args.J, args.steps, 2), np.float32)
    started = time.perf_counter()
    for s in range(args.sample):
        km = KMeans(n_clusters=args.J, n_init=10, random_state=s).fit(
            traj[s].reshape(len(traj[s]), -1).astype(np.float64), sample_weight=weights[s])
        centroids[s] = km.cluster_centers_.reshape(args.J, args.steps, 2)
    return time.perf_counter() - started, centroids, peak_rss_mb()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--scenarios", type=int, default=205942)
    parser.add_argument("--members", type=int, default=10)
    parser.add_argument("--modes", type=int, default=6)
    parser.add_argument("--steps", type=int, default=30)
    parser.add_argument("--J", type=int, default=6)
    parser.add_argument("--restarts", type=int, default=10)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--chunk-size", type=int, default=4096,
                        help="scenarios read and passed per call (the stage's chunk size)")
    parser.add_argument("--batch-size", type=int, default=256,
                        help="weighted_kmeans batch_size (scenarios per tensor batch)")
    parser.add_argument("--threads", type=int, default=2, help="torch threads per process")
    parser.add_argument("--workers", type=int, default=1, help="processes (loky)")
    parser.add_argument("--sample", type=int, default=1000,
                        help="scenarios for the sklearn baseline and the inertia ratio")
    parser.add_argument("--skip-nms", action="store_true")
    parser.add_argument("--rerun-sklearn", action="store_true",
                        help="time sklearn again instead of reusing the saved baseline")
    parser.add_argument("--predictions", type=Path, default=None,
                        help="cluster real prediction shards (PRED/<member>/) instead of the "
                        "synthetic workload; --scenarios/--members/--modes/--steps then come "
                        "from the data")
    parser.add_argument("--data-dir", type=Path, default=Path(os.environ.get(
        "TMPDIR", "/tmp")) / "teachers-bench")
    args = parser.parse_args()

    from teachers.cluster.kmeans import weighted_inertia

    print(f"load average at start: {os.getloadavg()}; {os.cpu_count()} cores; "
          f"{args.workers} worker(s) x {args.threads} torch thread(s)")
    with ProcessPoolExecutor(1, mp_context=multiprocessing.get_context("spawn")) as pool:
        if args.predictions is None:  # built in a child process: keeps this one small
            workload = pool.submit(Workload, args.data_dir, args).result()
        else:
            workload = pool.submit(Workload.from_predictions, args.data_dir,
                                   args.predictions).result()
    args.scenarios, args.steps = workload.scenarios, workload.steps
    args.sample = min(args.sample, args.scenarios)
    traj, weights = workload.read(0, args.sample)
    rows = []
    for method in ["kmeans"] + ([] if args.skip_nms else ["nms"]):
        seconds, with_startup, mean_inertia, centroids, masks, rss = run_ours(
            workload, args, method)
        ours_inertia = weighted_inertia(traj, weights, centroids, masks)
        name = f"ours {method}" + (f" (R={args.restarts})" if method == "kmeans" else "")
        rows.append([name, args.scenarios, seconds, mean_inertia, rss, ours_inertia])
        print(f"{name}: {seconds:.1f} s in the loop, {with_startup:.1f} s with process "
              f"start-up; load average {os.getloadavg()}")
    cache = workload.traj_path.with_name(workload.traj_path.stem + f".sklearn{args.sample}.npz")
    if cache.exists() and not args.rerun_sklearn:
        saved = np.load(cache)
        sk_seconds, sk_centroids, sk_rss = (float(saved["seconds"]), saved["centroids"],
                                            float(saved["rss_mb"]))
        print(f"sklearn baseline from {cache} (measured at load {saved['load']})")
    else:
        with ProcessPoolExecutor(1, mp_context=multiprocessing.get_context("spawn")) as pool:
            sk_seconds, sk_centroids, sk_rss = pool.submit(run_sklearn, workload, args).result()
        np.savez(cache, seconds=sk_seconds, centroids=sk_centroids, rss_mb=sk_rss,
                 load=np.asarray(os.getloadavg()))
    sk_inertia = weighted_inertia(traj, weights, sk_centroids)
    for row in rows:
        row[5] = float((row[5] / sk_inertia).mean())
    rows.append(["sklearn KMeans n_init=10 (sample)", args.sample, sk_seconds,
                 float(sk_inertia.mean()), sk_rss, 1.0])
    full = sk_seconds / args.sample * args.scenarios
    rows.append(["sklearn KMeans n_init=10 (extrapolated)", args.scenarios, full, float("nan"),
                 float("nan"), 1.0])
    print(f"\nworkload: {args.scenarios} scenarios x {workload.points} trajectories x "
          f"{args.steps} steps, J={args.J}")
    header = (f"{'method':42s} {'scenarios':>9s} {'seconds':>9s} {'scen/s':>9s} "
              f"{'peak RSS MB':>11s} {'mean inertia m2':>15s} {'ratio vs sklearn':>16s}")
    print(header)
    print("-" * len(header))
    # Each row's RSS is the peak of the process(es) that ran it, libraries included.
    for name, count, seconds, inertia, rss, ratio in rows:
        print(f"{name:42s} {count:9d} {seconds:9.1f} {count / seconds:9.0f} {rss:11.0f} "
              f"{inertia:15.4f} {ratio:16.4f}")
    print(f"\nload average at end: {os.getloadavg()}")


if __name__ == "__main__":
    main()
