#!/usr/bin/env python3
"""Interleaved A/B timing of two `transmotion` binaries (say, before and after
a refactor) on the benchmark workloads, 1 and 2 threads.

    python3 benches/ab.py OLD_BINARY NEW_BINARY [--rounds 4] [--quick] [--old-env K=V] [--new-env K=V]

With --old-env / --new-env, the two sides run with those environment variables
(the same binary twice, say: `--old-env TRANSMOTION_PLAN=fixed --new-env
TRANSMOTION_PLAN=measure` compares the fixed kernel plan with a measured one).

Each round runs every workload once with each binary, the order alternating
between rounds, so that the host's slow spells fall on both alike. A run is
`transmotion bench` (its own warm-up, then K timed predictions; the last line
`median_us=... p99_us=...`). Printed per workload: each binary's median of the
round medians, the best round, its p99 (median over rounds), and new/old of
the medians. Plain standard-library Python; compares only within one run.
"""
import argparse
import os
import statistics
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
# (preset, agents, iterations): iterations sized for about 1 s a run.
WORKLOADS = [("jrdb", 1, 400), ("jrdb", 16, 40), ("jta", 1, 40), ("traj", 1, 500), ("traj", 8, 100)]
QUICK = [("jrdb", 1, 200), ("jta", 1, 20), ("traj", 8, 50)]


def bench(exe: str, preset: str, n: int, threads: int, iters: int, env: dict) -> tuple[float, float]:
    weights = ROOT / "tests" / "fixtures" / f"{preset}-full.weights.safetensors"
    out = subprocess.run([exe, "bench", "--weights", str(weights), "--agents", str(n),
                          "--threads", str(threads), "--iters", str(iters)],
                         check=True, capture_output=True, text=True, env={**os.environ, **env}).stdout
    last = out.strip().splitlines()[-1]
    fields = dict(kv.split("=") for kv in last.split())
    return float(fields["median_us"]), float(fields["p99_us"])


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("old")
    ap.add_argument("new")
    ap.add_argument("--rounds", type=int, default=4)
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--old-env", action="append", default=[], metavar="K=V")
    ap.add_argument("--new-env", action="append", default=[], metavar="K=V")
    args = ap.parse_args()
    envs = {who: dict(kv.split("=", 1) for kv in getattr(args, f"{who}_env")) for who in ("old", "new")}
    cpu = next((l.split(":", 1)[1].strip() for l in open("/proc/cpuinfo") if l.startswith("model name")), "?")
    print(f"CPU: {cpu}; {args.rounds} interleaved rounds; old env {envs['old']}, new env {envs['new']}")
    print(f"{'workload':16} {'old median':>11} {'new median':>11} {'old best':>9} {'new best':>9}"
          f" {'old p99':>8} {'new p99':>8} {'new/old':>8}")
    for preset, n, iters in (QUICK if args.quick else WORKLOADS):
        for threads in (1, 2):
            runs = {"old": [], "new": []}
            for r in range(args.rounds):
                order = ("old", "new") if r % 2 == 0 else ("new", "old")
                for who in order:
                    runs[who].append(bench(getattr(args, who), preset, n, threads, iters, envs[who]))
            med = {k: statistics.median(m for m, _ in v) for k, v in runs.items()}
            best = {k: min(m for m, _ in v) for k, v in runs.items()}
            p99 = {k: statistics.median(p for _, p in v) for k, v in runs.items()}
            print(f"{preset} N={n} t={threads}".ljust(16)
                  + f" {med['old']:11.1f} {med['new']:11.1f} {best['old']:9.1f} {best['new']:9.1f}"
                  + f" {p99['old']:8.1f} {p99['new']:8.1f} {med['new'] / med['old']:8.3f}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
