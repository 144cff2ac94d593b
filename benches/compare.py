#!/usr/bin/env python3
"""Side-by-side latency of Social-Transmotion: PyTorch eager, ONNX Runtime and
the transmotion engine, in one run on one machine (issue 5). Writes BENCHMARKS.md.

    .venv/bin/python benches/compare.py                 # everything (about 10 minutes)
    .venv/bin/python benches/compare.py --quick         # fewer workloads / iterations (a smoke test)
    .venv/bin/python benches/compare.py --frames-only   # the all-agent job alone (a few minutes)

What it does, in order:

1. builds the engine (`cargo build --release -p transmotion-cli`, and the two plain
   bench programs `engine_times` and `peak`);
2. measures the machine's fp32 GEMM peak on 1 and 2 threads (`benches/peak.rs`:
   a 1536^3 GEMM through the engine's faer GEMM, and a register-only FMA loop;
   plus `torch.mm` of the same size), at the start and at the end of the run, and a
   quick sample (`peak --quick`, `torch.mm` best of 3) after every workload and every
   all-agent job; the limit uses the median of these samples per thread count;
3. for every workload (real-width fixture models, batch of one scene, every cue
   of the model, the synthetic scene of `transmotion bench`): checks that all
   three agree on the prediction (engine through the Rust API and through
   `transmotion predict` on the scene as JSON), max abs diff in metres,
   failing loudly above 1e-3 m;
4. times the forward pass of each implementation on 1 and 2 threads, in
   interleaved chunks (PyTorch, ORT, engine, rotating) so that a burst of load
   from other users of the machine hits all three alike, pooling each one's
   chunks into one median and p99;
5. the all-agent job (every primary of the densest univ / zara2 test frame, each
   with its neighbours by eval's rule; `FRAME_JOBS`): ONNX Runtime on one batch of
   every primary's scene against the engine's `predict_batch` over the same scenes
   (`benches/frame_times.rs`), checked (max abs diff) and timed interleaved on 1 and
   2 threads (`--frames-only`: this and the peak alone; `--frame-jobs` picks jobs);
6. writes BENCHMARKS.md (tables, FLOPs, GFLOPS, % of peak, jitter, goals).

The three:

* PyTorch eager: the reference `converter/model.py` `SocialTransmotion` (eval,
  frozen tables) under `torch.inference_mode()`, `torch.set_num_threads(t)`,
  inputs prepared once; only `model(inputs, agent_mask)` is timed.
* ONNX Runtime: `torch.onnx.export` (TorchScript exporter, opset 17, static
  shapes, one export per workload) of a thin wrapper of the reference that
  takes the normalised cue tensors of one unpadded scene (no masks: the same
  modules and operations as the reference's forward for a scene without
  padding); `ORT_ENABLE_ALL`, `intra_op_num_threads = t`,
  `inter_op_num_threads = 1`, sequential execution.
* engine: `Session::predict` through the Rust API (`benches/engine_times.rs`,
  a session per thread count), which includes the scene normalisation; every
  call's time is printed and pooled here.
"""

from __future__ import annotations

import argparse
import dataclasses
import datetime
import json
import math
import os
import platform
import re
import shlex
import subprocess
import sys
import tempfile
import time
import warnings
from dataclasses import dataclass, field
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "converter"))

import numpy as np  # noqa: E402
import torch  # noqa: E402

from model import CUE_KEYS, SocialTransmotion, load_weights_file  # noqa: E402
from normalise import denormalise, normalise_scene  # noqa: E402

#: (preset, agent counts) of issue 5.
WORKLOADS = [("jrdb", [1, 4, 16, 64]), ("jta", [1, 4, 16]), ("traj", [1, 8, 32])]
QUICK_WORKLOADS = [("jrdb", [1, 16]), ("jta", [1]), ("traj", [8])]
THREADS = [1, 2]
TOLERANCE_M = 1e-3
PRESET_LABEL = {"jrdb": "jrdb (traj + 2D box, S=30)", "jta": "jta (all cues, S=435)",
                "traj": "traj only 8+12 (S=20)"}


def weights_path(preset: str) -> Path:
    return ROOT / "tests" / "fixtures" / f"{preset}-full.weights.safetensors"


# ---------------------------------------------------------------- FLOPs

def flops(cfg, n: int) -> int:
    """FLOPs of one prediction as the engine computes it (2 x multiply-adds of
    every GEMM; softmax, layer norm, bias/residual adds, ReLU, table adds and
    the normalisation excluded). Mirrors `flops` in benches/common/mod.rs.

    Embeddings: per agent, per cue, tokens x channels x D.
    Encoder layer with q query rows over r key/value rows:
        K,V 2*r*D*2D + Q 2*q*D*D + QK^T 2*q*r*D + PV 2*q*r*D + out 2*q*D*D + FF 2*q*D*F*2.
    CMT: per agent (L_cmt - 1) layers (r = q = S) + last layer (r = S, q = T).
    ST:  (L_st - 1) layers (r = q = N*T) + last layer (r = N*T, q = T_pred:
         the primary's predicted frames, all the head reads).
    Head: fc_out_traj on the T_pred query rows, 2*T_pred*D*2.
    """
    d, f = cfg.d_model, cfg.dim_feedforward
    s, t = cfg.seq_len, cfg.t_total
    channels = {"traj": 2, "box_3d": 4, "box_2d": 4, "pose_3d": 3, "pose_2d": 2}
    embed = sum(2 * cfg.cue_tokens(c) * channels[c] * d for c in cfg.cues)

    def layer(r: int, q: int) -> int:
        return 2 * r * d * 2 * d + 2 * q * d * d + 2 * q * r * d * 2 + 2 * q * d * d + 2 * q * d * f * 2

    cmt = n * ((cfg.num_layers_local - 1) * layer(s, s) + layer(s, t))
    st = (cfg.num_layers_global - 1) * layer(n * t, n * t) + layer(n * t, cfg.t_pred)
    head = 2 * cfg.t_pred * d * 2
    return n * embed + cmt + st + head


# ---------------------------------------------------------------- the scene

def synthetic_scene(cfg, n: int) -> dict:
    """`transmotion bench`'s synthetic scene (cli/src/synthetic.rs and
    benches/common/mod.rs) as a normalise.py scene dict (float64)."""
    t_obs, joints = cfg.t_obs, cfg.joints
    scene = {"trajectory": np.zeros((n, t_obs, 2))}
    for cue in cfg.cues[1:]:
        shape = {"box_3d": (n, t_obs, 4), "box_2d": (n, t_obs, 4),
                 "pose_3d": (n, t_obs, joints, 3), "pose_2d": (n, t_obs, joints, 2)}[cue]
        scene[CUE_KEYS[cue]] = np.zeros(shape)
    for a in range(n):
        x0, y0 = a * 0.7, (a % 5) * 1.1
        for t in range(t_obs):
            x, y = x0 + 0.4 * t, y0 + 0.05 * t
            scene["trajectory"][a, t] = (x, y)
            if "box_3d" in scene:
                scene["box_3d"][a, t] = (1.7, 0.6, 0.5, 0.1 * t)
            if "box_2d" in scene:
                scene["box_2d"][a, t] = (300.0 + 10.0 * t, 200.0, 60.0, 160.0)
            for key, ch in (("pose_3d", 3), ("pose_2d", 2)):
                if key in scene:
                    for j in range(joints):
                        scene[key][a, t, j] = (x + 0.01 * j, y - 0.02 * j, 0.08 * j)[:ch]
    scene["primary"] = 0
    return scene


def scene_json(scene: dict, cfg) -> dict:
    """The same scene in the scene JSON of `transmotion predict`."""
    n = scene["trajectory"].shape[0]
    agents = []
    for a in range(n):
        agent = {"id": f"agent-{a}"}
        for cue in cfg.cues:
            key = CUE_KEYS[cue]
            agent[key] = scene[key][a].tolist()
        agents.append(agent)
    return {"agents": agents, "primary": 0}


# ---------------------------------------------------------------- ONNX

class OnePlainScene(torch.nn.Module):
    """The reference forward for one unpadded scene, taking only the normalised
    cue tensors [1, N, ...] in model cue order: the same modules and ops as
    `SocialTransmotion.forward` with an all-True agent mask, without the masks
    (which for an unpadded scene exclude nothing)."""

    def __init__(self, model: SocialTransmotion) -> None:
        super().__init__()
        self.m = model

    def forward(self, *cues):
        m, c = self.m, self.m.cfg
        tokens = m._embed(dict(zip(c.cues, cues)))  # [1, N, S, D]
        n, t, d = tokens.shape[1], c.t_total, c.d_model
        x = tokens[0].transpose(0, 1)  # [S, N, D]
        h = (m.local_former(x) * c.output_scale + x)[:t]  # [T, N, D]
        s_in = h.transpose(0, 1).reshape(1, n * t, d).transpose(0, 1)  # [N*T, 1, D]
        g = m.global_former(s_in) * c.output_scale + s_in
        return m.fc_out_traj(g[:t])[c.t_obs:].transpose(0, 1)  # [1, t_pred, 2]


def export_onnx(model: SocialTransmotion, cue_arrays: list[np.ndarray], path: Path) -> None:
    wrapper = OnePlainScene(model).eval()
    args = tuple(torch.from_numpy(a) for a in cue_arrays)
    names = [CUE_KEYS[c] for c in model.cfg.cues]
    with warnings.catch_warnings(), torch.no_grad():
        warnings.simplefilter("ignore")
        torch.onnx.export(wrapper, args, str(path), dynamo=False, opset_version=17,
                          input_names=names, output_names=["prediction"], do_constant_folding=True)


def ort_session(path: Path, threads: int):
    import onnxruntime as ort

    so = ort.SessionOptions()
    so.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    so.intra_op_num_threads = threads
    so.inter_op_num_threads = 1
    so.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
    return ort.InferenceSession(str(path), so, providers=["CPUExecutionProvider"])


# ---------------------------------------------------------------- machine load

def cpu_busy_s() -> float:
    """Busy CPU seconds of the whole machine since boot (/proc/stat)."""
    with open("/proc/stat") as f:
        v = [int(x) for x in f.readline().split()[1:]]
    user, nice, system, idle, iowait, irq, softirq, steal = (v + [0] * 8)[:8]
    return (user + nice + system + irq + softirq + steal) / os.sysconf("SC_CLK_TCK")


def own_cpu_s() -> float:
    t = os.times()
    return t.user + t.system + t.children_user + t.children_system


class LoadMeter:
    """CPU used by *other* processes (in cores) over a stretch of wall time."""

    def __init__(self) -> None:
        self.wall, self.busy, self.own = time.perf_counter(), cpu_busy_s(), own_cpu_s()

    def others_cores(self) -> float:
        wall = time.perf_counter() - self.wall
        others = (cpu_busy_s() - self.busy) - (own_cpu_s() - self.own)
        return max(0.0, others / wall) if wall > 0 else 0.0


# ---------------------------------------------------------------- timing

@dataclass
class Times:
    us: list[float] = field(default_factory=list)
    cpu_us: list[float] = field(default_factory=list)  # calling thread's on-CPU time per call
    cpu_s: float = 0.0
    wall_s: float = 0.0
    threads_effective: int = 0
    # the engine's chunks on 2+ threads: each chunk's median (µs) and the two cores' hand-off round trip
    # (ns) engine_times measured just before and just after it
    chunks: list[dict] = field(default_factory=list)

    def median(self) -> float:
        return float(np.median(self.us))

    def p99(self) -> float:
        s = sorted(self.us)
        return s[round((len(s) - 1) * 0.99)]

    def cpu_median(self) -> float:
        return float(np.median(self.cpu_us)) if self.cpu_us else float("nan")

    def cpu_p99(self) -> float:
        s = sorted(self.cpu_us)
        return s[round((len(s) - 1) * 0.99)] if s else float("nan")

    def cores(self) -> float:
        return self.cpu_s / self.wall_s if self.wall_s else float("nan")


def time_calls(fn, iters: int, out: Times) -> None:
    c0, w0 = time.process_time(), time.perf_counter()
    for _ in range(iters):
        c = time.thread_time_ns()
        t0 = time.perf_counter_ns()
        fn()
        t1 = time.perf_counter_ns()
        out.cpu_us.append((time.thread_time_ns() - c) / 1e3)
        out.us.append((t1 - t0) / 1e3)
    out.cpu_s += time.process_time() - c0
    out.wall_s += time.perf_counter() - w0


def run_engine(exe: Path, weights: Path, n: int, threads: int, iters: int, warmup: int) -> dict:
    r0, w0 = os.times(), time.perf_counter()
    proc = subprocess.run([str(exe), "--weights", str(weights), "--agents", str(n), "--threads", str(threads),
                           "--iters", str(iters), "--warmup", str(warmup)],
                          capture_output=True, text=True, check=False)
    r1, wall = os.times(), time.perf_counter() - w0
    if proc.returncode != 0:
        raise SystemExit(f"engine_times failed ({proc.returncode}):\n{proc.stderr}")
    out = dict(line.split("=", 1) for line in proc.stdout.splitlines() if "=" in line)
    pred = np.array([[float(v) for v in p.split(",")] for p in out["prediction"].split(";")], dtype=np.float32)
    times = [float(v) for v in out["times_us"].split(",")] if out.get("times_us") else []
    cpu_us = [float(v) for v in out["cpu_us"].split(",")] if out.get("cpu_us") else []
    cpu = (r1.children_user - r0.children_user) + (r1.children_system - r0.children_system)
    handoff = [float(v) for v in out["handoff_ns"].split(",")] if out.get("handoff_ns") else []
    return {"pred": pred, "times": times, "cpu_us": cpu_us, "threads_effective": int(out["threads_effective"]),
            "cpu_s": cpu, "wall_s": wall, "handoff_ns": handoff}


# ---------------------------------------------------------------- build, machine, peak

def sh(cmd: list[str], **kw) -> str:
    return subprocess.run(cmd, capture_output=True, text=True, check=True, cwd=ROOT, **kw).stdout


def build() -> dict[str, Path]:
    print("building: cargo build --release -p transmotion-cli; "
          "cargo bench --no-run --bench engine_times --bench frame_times --bench peak", flush=True)
    subprocess.run(["cargo", "build", "--release", "-p", "transmotion-cli"], cwd=ROOT, check=True)
    out = subprocess.run(["cargo", "bench", "--no-run", "--bench", "engine_times", "--bench", "frame_times",
                          "--bench", "peak",
                          "--message-format=json"], cwd=ROOT, check=True, capture_output=True, text=True).stdout
    exes = {}
    for line in out.splitlines():
        msg = json.loads(line)
        if msg.get("reason") == "compiler-artifact" and msg.get("executable") and "bench" in msg["target"]["kind"]:
            exes[msg["target"]["name"]] = Path(msg["executable"])
    exes["transmotion"] = ROOT / "target" / "release" / "transmotion"
    return exes


def newest_bench(name: str) -> Path:
    """The most recently built bench executable `name` (for --no-build)."""
    found = [p for p in (ROOT / "target" / "release" / "deps").glob(f"{name}-*")
             if p.suffix == "" and os.access(p, os.X_OK)]
    if not found:
        raise SystemExit(f"no built {name} bench: run without --no-build")
    return max(found, key=os.path.getmtime)


def machine() -> dict[str, str]:
    info = {}
    lscpu = sh(["lscpu"])
    for key in ("Model name", "CPU(s)", "Thread(s) per core", "Core(s) per socket", "Socket(s)", "CPU family",
                "Model", "Hypervisor vendor", "L1d cache", "L2 cache", "L3 cache", "CPU max MHz", "BogoMIPS"):
        m = re.search(rf"^{re.escape(key)}:\s*(.+)$", lscpu, re.M)
        if m:
            info[key] = m.group(1).strip()
    flags = re.search(r"^Flags:\s*(.+)$", lscpu, re.M)
    flags = set(flags.group(1).split()) if flags else set()
    info["SIMD flags"] = ", ".join(f"{f} {'yes' if f in flags else 'no'}"
                                   for f in ("avx512f", "avx512bw", "avx512vl", "avx2", "fma"))
    with open("/proc/meminfo") as f:
        kb = int(re.search(r"MemTotal:\s+(\d+)", f.read()).group(1))
    info["Memory"] = f"{kb / 2**20:.1f} GiB"
    info["OS"] = f"{platform.system()} {platform.release()}"
    return info


def versions() -> dict[str, str]:
    import onnx
    import onnxruntime

    lock = (ROOT / "Cargo.lock").read_text()
    faer = re.search(r'name = "faer"\nversion = "([^"]+)"', lock)
    commit = sh(["git", "rev-parse", "--short", "HEAD"]).strip()
    dirty = " (with uncommitted changes)" if sh(["git", "status", "--porcelain", "--untracked-files=no"]).strip() else ""
    return {
        "engine": f"transmotion at commit {commit}{dirty}",
        "rustc": sh(["rustc", "--version"]).strip(),
        "faer": faer.group(1) if faer else "?",
        "Python": platform.python_version(),
        "torch": f"{torch.__version__} (intra-op backend: {torch.__config__.parallel_info().splitlines()[0]})",
        "onnxruntime": onnxruntime.__version__,
        "onnx": onnx.__version__,
        "numpy": np.__version__,
    }


def torch_gemm_gflops(threads: int, n: int = 1536, reps: int = 6) -> tuple[float, float]:
    """(best wall-clock, best on-CPU of the calling thread) GFLOPS of torch.mm."""
    torch.set_num_threads(threads)
    a, b = torch.rand(n, n), torch.rand(n, n)
    with torch.inference_mode():
        torch.mm(a, b)
        best, best_cpu = math.inf, math.inf
        for _ in range(reps):
            c0, t0 = time.thread_time(), time.perf_counter()
            torch.mm(a, b)
            best = min(best, time.perf_counter() - t0)
            best_cpu = min(best_cpu, time.thread_time() - c0)
    return 2 * n ** 3 / best / 1e9, 2 * n ** 3 / best_cpu / 1e9


def peak(exes: dict[str, Path], quick: bool = False) -> dict[str, float]:
    """One peak sample: `peak` (with `--quick`: its GEMMs only, best of 3) and torch.mm (quick: best of 3)."""
    cmd = [str(exes["peak"])] + (["--quick"] if quick else [])
    out = subprocess.run(cmd, capture_output=True, text=True, check=True).stdout
    vals = {k: float(v) for k, v in re.findall(r"(\w+_gflops)=([\d.]+)", out.splitlines()[-1])}
    reps = 3 if quick else 6
    vals["torch_1t_gflops"], vals["torch_1t_cpu_gflops"] = torch_gemm_gflops(1, reps=reps)
    vals["torch_2t_gflops"], _ = torch_gemm_gflops(2, reps=reps)
    return vals


class PeakSamples:
    """Every peak sample of a run, in order: the full ones at the start and the end, quick ones between
    workloads. Each is the dict of `peak` plus `at` (what ran just before), `quick` and `t_s` (seconds since
    the start of the run)."""

    def __init__(self, exes: dict[str, Path]) -> None:
        self.exes, self.t0, self.samples = exes, time.perf_counter(), []

    def take(self, at: str, quick: bool = True) -> dict:
        t_s = time.perf_counter() - self.t0
        vals = peak(self.exes, quick)
        self.samples.append({"at": at, "quick": quick, "t_s": round(t_s, 1), **vals})
        print(f"  peak sample ({at}{', quick' if quick else ''}): 1t {sample_peak(vals, 1):.1f}, "
              f"2t {sample_peak(vals, 2):.1f} GFLOPS", flush=True)
        return vals


# ---------------------------------------------------------------- one workload

@dataclass
class Row:
    preset: str
    n: int
    threads: int
    flops: int
    iters: dict[str, int]
    torch: Times
    ort: Times
    engine: Times
    others_cores: float


# ---------------------------------------------------------------- the all-agent job (real frames)

#: The real frames (benches/common/frames.rs, the same rule): name -> (test file under the
#: ETH-UCY folder, shipped weights). The job of a frame: every primary of the densest
#: end-of-observation frame, each with its neighbours under eval's rule.
FRAME_SPECS = {"univ": ("univ/test/students001.txt", "weights/eth-ucy-univ.safetensors"),
               "zara2": ("zara2/test/crowds_zara02.txt", "weights/eth-ucy-zara2.safetensors")}
#: (frame, cap) jobs that ONNX Runtime runs too. Every scene of each has the same agent count
#: (checked), so the batch needs no padding.
FRAME_JOBS = [("univ", None), ("univ", 16), ("zara2", None)]
QUICK_FRAME_JOBS = [("univ", 16)]


def eth_ucy_root() -> Path:
    return Path(os.environ.get("TRANSMOTION_ETH_UCY", ROOT / ".." / "shared" / "data" / "eth-ucy"))


def job_flops(cfg, agents: list[int]) -> int:
    """FLOPs of a job: one forward per primary, each `flops` of its scene's agent count.
    Mirrors `frames::job_flops` in benches/common/frames.rs."""
    return sum(flops(cfg, n) for n in agents)


def job_label(name: str, cap: int | None) -> str:
    return f"{name} {'uncapped' if cap is None else f'k{cap}'}"


def frame_job(name: str, cap: int | None, cfg) -> dict:
    """The densest end-of-observation frame of the file (most samples; ties: the earliest) and
    its samples, in eval's order, by converter/data.py (eval's protocol)."""
    from data import read_txt, windows_from_array

    path = eth_ucy_root() / FRAME_SPECS[name][0]
    rows = read_txt(str(path))
    frames = np.unique(rows[:, 0])
    samples = windows_from_array(rows, cfg.t_obs, cfg.t_pred, cfg.person_rows, path.name, neighbours=cap)
    ends = [float(frames[int(s.source.rsplit(":", 1)[1]) + cfg.t_obs - 1]) for s in samples]
    counts: dict[float, int] = {}
    for f in ends:
        counts[f] = counts.get(f, 0) + 1
    best = max(counts.values())
    frame = next(f for f, n in counts.items() if n == best)
    chosen = [s for s, f in zip(samples, ends) if f == frame]
    return {"label": job_label(name, cap), "file": FRAME_SPECS[name][0], "frame": frame,
            "peds": [float(s.ids[0][4:]) for s in chosen], "agents": [s.num_agents for s in chosen],
            "samples": chosen}


class PlainBatch(torch.nn.Module):
    """`OnePlainScene` for a batch of B unpadded scenes of the same N agents: cue tensors
    [B, N, ...]; the CMT over all B·N agents, the ST over each scene's N·T tokens (one batch
    element per scene), the head on each primary's predicted frames: [B, t_pred, 2]."""

    def __init__(self, model: SocialTransmotion) -> None:
        super().__init__()
        self.m = model

    def forward(self, *cues):
        m, c = self.m, self.m.cfg
        tokens = m._embed(dict(zip(c.cues, cues)))  # [B, N, S, D]
        b, n, s, d = tokens.shape
        t = c.t_total
        x = tokens.reshape(b * n, s, d).transpose(0, 1)  # [S, B*N, D]
        h = (m.local_former(x) * c.output_scale + x)[:t]  # [T, B*N, D]
        s_in = h.transpose(0, 1).reshape(b, n * t, d).transpose(0, 1)  # [N*T, B, D]
        g = m.global_former(s_in) * c.output_scale + s_in
        return m.fc_out_traj(g[:t])[c.t_obs:].transpose(0, 1)  # [B, t_pred, 2]


def export_onnx_batch(model: SocialTransmotion, cue_arrays: list[np.ndarray], path: Path) -> None:
    wrapper = PlainBatch(model).eval()
    args = tuple(torch.from_numpy(a) for a in cue_arrays)
    names = [CUE_KEYS[c] for c in model.cfg.cues]
    with warnings.catch_warnings(), torch.no_grad():
        warnings.simplefilter("ignore")
        torch.onnx.export(wrapper, args, str(path), dynamo=False, opset_version=17,
                          input_names=names, output_names=["prediction"], do_constant_folding=True)


def run_frame_engine(exe: Path, name: str, cap: int | None, threads: int, iters: int, warmup: int,
                     check: bool = False) -> dict:
    cmd = [str(exe), "--frame", name, "--threads", str(threads), "--iters", str(iters), "--warmup", str(warmup)]
    if cap is not None:
        cmd += ["--cap", str(cap)]
    if not check:
        cmd.append("--no-check")
    r0, w0 = os.times(), time.perf_counter()
    proc = subprocess.run(cmd, capture_output=True, text=True, check=False)
    r1, wall = os.times(), time.perf_counter() - w0
    if proc.returncode != 0:
        raise SystemExit(f"frame_times failed ({proc.returncode}): {shlex.join(cmd)}\n{proc.stderr}")
    out = dict(line.split("=", 1) for line in proc.stdout.splitlines() if "=" in line)
    pred = np.array([[[float(v) for v in p.split(",")] for p in s.split(";")] for s in out["predictions"].split("|")])
    return {"pred": pred, "frame": float(out["frame"]), "peds": [float(p) for p in out["peds"].split(",")],
            "agents": [int(a) for a in out["agents"].split(",")], "flops": int(out["flops"]),
            "times": [float(v) for v in out["times_us"].split(",")] if out.get("times_us") else [],
            "cpu_us": [float(v) for v in out["cpu_us"].split(",")] if out.get("cpu_us") else [],
            "threads_effective": int(out["threads_effective"]),
            "cpu_s": (r1.children_user - r0.children_user) + (r1.children_system - r0.children_system),
            "wall_s": wall}


@dataclass
class FrameRow:
    job: str
    file: str
    frame: float
    primaries: int
    agents: int
    threads: int
    flops: int
    iters: dict[str, int]
    ort: Times
    engine: Times
    others_cores: float


def measure_frames(args, exes: dict[str, Path], tmp: Path, jobs,
                   samples: PeakSamples | None = None) -> tuple[list, list[FrameRow]] | None:
    """Checks, then times, ONNX Runtime and the engine on each real frame's job (see FRAME_JOBS).
    Returns (checks, rows), or None after a numerical mismatch (printed)."""
    checks, prepared = [], []
    print("all-agent job: loading frames, exporting, checking numerics ...", flush=True)
    for name, cap in jobs:
        model, cfg = load_weights_file(str(ROOT / FRAME_SPECS[name][1]))
        job = frame_job(name, cap, cfg)
        eng = run_frame_engine(exes["frame_times"], name, cap, 1, 0, 0, check=True)
        same = (eng["frame"] == job["frame"], eng["peds"] == job["peds"], eng["agents"] == job["agents"],
                eng["flops"] == job_flops(cfg, job["agents"]))
        if not all(same):
            raise SystemExit(f"{job['label']}: the engine's frame differs from converter/data.py's "
                             f"(frame, peds, agents, flops equal: {same}): engine frame {eng['frame']} "
                             f"agents {eng['agents']}, Python frame {job['frame']} agents {job['agents']}")
        if len(set(job["agents"])) != 1:
            raise SystemExit(f"{job['label']}: scenes of different agent counts {sorted(set(job['agents']))}: "
                             "the ONNX batch would need padding, which this script does not do")
        normed = [normalise_scene(s.scene([CUE_KEYS[c] for c in cfg.cues]), cfg) for s in job["samples"]]
        arrays = [np.ascontiguousarray(np.stack([inp[CUE_KEYS[c]] for inp, _ in normed])) for c in cfg.cues]
        origins = [o for _, o in normed]
        b, n = arrays[0].shape[:2]
        onnx_path = tmp / f"frame-{name}-{job['label'].split()[1]}.onnx"
        export_onnx_batch(model, arrays, onnx_path)
        feeds = {CUE_KEYS[c]: a for c, a in zip(cfg.cues, arrays)}
        sessions = {t: ort_session(onnx_path, t) for t in THREADS}
        raw = sessions[1].run(None, feeds)[0]
        p_ort = np.stack([denormalise(raw[i], origins[i]) for i in range(b)])
        torch.set_num_threads(1)
        with torch.inference_mode():
            t_inputs = {CUE_KEYS[c]: torch.from_numpy(a) for c, a in zip(cfg.cues, arrays)}
            raw_t = model(t_inputs, torch.ones(b, n, dtype=torch.bool)).numpy()
        p_torch = np.stack([denormalise(raw_t[i], origins[i]) for i in range(b)])
        p_eng = eng["pred"]  # the engine's own precision
        diffs = {"engine vs ONNX Runtime": float(np.abs(p_eng - p_ort).max()),
                 "engine vs PyTorch": float(np.abs(p_eng - p_torch).max()),
                 "ONNX Runtime vs PyTorch": float(np.abs(p_ort - p_torch).max())}
        checks.append((job["label"], diffs))
        print(f"  {job['label']}: {job['file']} frame {job['frame']:g}, {b} primaries x {n} agents, "
              f"{job_flops(cfg, job['agents']) / 1e9:.2f} GFLOP: "
              + ", ".join(f"{k} {v:.2e} m" for k, v in diffs.items()), flush=True)
        bad = {k: v for k, v in diffs.items() if not v <= TOLERANCE_M}
        if bad:
            print(f"NUMERICAL MISMATCH on {job['label']}: {bad} (tolerance {TOLERANCE_M} m)", file=sys.stderr)
            return None
        prepared.append((name, cap, cfg, job, b, n, sessions, feeds))

    rows: list[FrameRow] = []
    for name, cap, cfg, job, b, n, sessions, feeds in prepared:
        for threads in THREADS:
            meter = LoadMeter()
            sess = sessions[threads]

            def ort_call():
                sess.run(None, feeds)

            ort_call()
            t0 = time.perf_counter()
            ort_call()
            est = {"ort": time.perf_counter() - t0}
            probe = run_frame_engine(exes["frame_times"], name, cap, threads, 2, 1)
            est["engine"] = float(np.median(probe["times"])) / 1e6
            iters = {k: int(min(args.max_iters, max(args.min_iters, args.seconds / v), max(3, args.max_seconds / v)))
                     for k, v in est.items()}
            times = {k: Times() for k in est}
            times["engine"].threads_effective = probe["threads_effective"]
            order = ["ort", "engine"]
            for r in range(args.rounds):
                for which in order[r % 2:] + order[:r % 2]:
                    chunk = iters[which] // args.rounds + (1 if r < iters[which] % args.rounds else 0)
                    if chunk == 0:
                        continue
                    time.sleep(0.1)
                    if which == "ort":
                        time_calls(ort_call, chunk, times["ort"])
                    else:
                        e = run_frame_engine(exes["frame_times"], name, cap, threads, chunk, 1)
                        times["engine"].us += e["times"]
                        times["engine"].cpu_us += e["cpu_us"]
                        times["engine"].cpu_s += e["cpu_s"]
                        times["engine"].wall_s += e["wall_s"]
            row = FrameRow(job["label"], job["file"], job["frame"], b, n, threads, job_flops(cfg, job["agents"]),
                           iters, times["ort"], times["engine"], meter.others_cores())
            rows.append(row)
            print(f"  {row.job:14} t={threads}: ort {row.ort.median() / 1e3:9.1f} ms  engine "
                  f"{row.engine.median() / 1e3:9.1f} ms (ran {row.engine.threads_effective} thread(s))  "
                  f"iters {iters}  others {row.others_cores:.2f} cores", flush=True)
        if samples is not None:
            samples.take(job["label"])
    return checks, rows


def render_frames(frame_checks, frame_rows: list[FrameRow], peaks: dict) -> list[str]:
    """The section of the all-agent job."""
    if not frame_rows:
        return []
    L = ["## The all-agent job: every primary of a real frame\n"]
    L.append("Every tracked agent predicted, every frame: the job of one frame is every primary of the densest "
             "end-of-observation frame of a test file under eval's sample rule, each with its neighbours "
             "(uncapped: every agent seen in an observed frame; `k16`: the 16 nearest, `eval --neighbours 16`), "
             "one scene each, with that fold's shipped weights (D 64, F 256, 2 + 2 layers). The engine runs "
             "`Session::predict_batch` over the job's scenes (`benches/frame_times.rs`, the scenes of "
             "`benches/common/frames.rs`); ONNX Runtime runs an export of the reference (`PlainBatch`: the "
             "reference's modules for unpadded scenes) with every primary's scene as one batch element, one "
             "`run` per job (every scene has the same agent count: no padding). Times are per job, in ms. "
             "FLOPs: the sum of the FLOPs of each primary's forward (the formula above, per scene; "
             "ONNX Runtime computes more: no last-layer pruning). vs ORT = ORT median / engine median "
             "(> 1: the engine is faster). % peak: engine GFLOPS against the measured GEMM peak of the row's "
             "thread count, and against the 2-thread peak (the medians of the peak samples).\n")
    L.append("Numerical agreement (every primary's world prediction, max abs diff in metres; tolerance "
             f"{TOLERANCE_M} m, the script aborts above it):\n")
    names = list(frame_checks[0][1])
    L.append("| job | " + " | ".join(names) + " |")
    L.append("|---|" + "---|" * len(names))
    for label, diffs in frame_checks:
        L.append(f"| {label} | " + " | ".join(f"{diffs[k]:.1e}" for k in names) + " |")
    L.append("")
    L.append("| job | file, frame | primaries × agents | t | GFLOP | ORT med / p99 | engine med / p99 | vs ORT | "
             "GFLOPS | % peak (t) | % 2-thread peak | cores ort/engine | iters ort/engine | others' load |")
    L.append("|---|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    for r in frame_rows:
        e, o = r.engine, r.ort
        tag = "" if e.threads_effective == r.threads else " (1t)"
        gf = r.flops / e.median() / 1e3
        L.append(f"| {r.job} | {r.file} {r.frame:g} | {r.primaries} × {r.agents} | {r.threads} | "
                 f"{r.flops / 1e9:.2f} | {o.median() / 1e3:.1f} / {o.p99() / 1e3:.1f} | "
                 f"{e.median() / 1e3:.1f} / {e.p99() / 1e3:.1f}{tag} | {o.median() / e.median():.2f}x | "
                 f"{gf:.1f} | {100 * gf / peaks[r.threads]:.0f}% | {100 * gf / peaks[2]:.0f}% | "
                 f"{o.cores():.1f}/{e.cores():.1f} | {r.iters['ort']}/{r.iters['engine']} | "
                 f"{r.others_cores:.2f} cores |")
    L.append("")
    return L


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", help="the report (default BENCHMARKS.md; with --frames-only BENCHMARKS-frames.md)")
    ap.add_argument("--seconds", type=float, default=3.0,
                    help="time budget per implementation per workload and thread count (default 3)")
    ap.add_argument("--min-iters", type=int, default=15)
    ap.add_argument("--max-seconds", type=float, default=30.0,
                    help="cap per implementation per workload and thread count: fewer than --min-iters iterations "
                         "(but at least 5) where one call is slower than max-seconds / min-iters (default 30)")
    ap.add_argument("--max-iters", type=int, default=400)
    ap.add_argument("--rounds", type=int, default=6,
                    help="interleaved chunks per implementation (default 6: the host has slow spells of seconds, "
                         "and more, shorter chunks spread each implementation over more of them)")
    ap.add_argument("--quick", action="store_true", help="a few workloads, 1 s budget: a smoke test")
    ap.add_argument("--frames-only", action="store_true",
                    help="only the all-agent job (the peak, then ORT and the engine on every primary of the densest "
                         "real frames); writes BENCHMARKS-frames.md unless --out")
    ap.add_argument("--no-frames", action="store_true", help="leave out the all-agent job")
    ap.add_argument("--frame-jobs", metavar="JOBS",
                    help="the all-agent jobs, comma-separated NAME or NAME:K (K nearest neighbours), e.g. "
                         "'univ,univ:16,zara2' (the default; --quick: 'univ:16')")
    ap.add_argument("--no-build", action="store_true", help="use the binaries already built")
    ap.add_argument("--label", default="", help="a line put at the top of BENCHMARKS.md")
    ap.add_argument("--json", help="also save every measurement here (default: BENCHMARKS.json next to --out)")
    ap.add_argument("--render", metavar="JSON",
                    help="measure nothing: rewrite --out from a saved --json (e.g. with new --notes)")
    ap.add_argument("--notes", help="a Markdown file appended to BENCHMARKS.md as its 'Notes' section "
                                    "(hand-written reading of the run)")
    args = ap.parse_args()
    if args.out is None:
        args.out = str(ROOT / ("BENCHMARKS-frames.md" if args.frames_only else "BENCHMARKS.md"))
    if args.render:
        saved = json.loads(Path(args.render).read_text())
        if "peak_samples" not in saved and not ("peak_start" in saved and "peak_end" in saved):
            raise SystemExit(f"{args.render}: neither peak_samples nor peak_start / peak_end: not a JSON "
                             "written by compare.py")
        rows = [Row(**{**r, **{k: Times(**r[k]) for k in ("torch", "ort", "engine")}}) for r in saved["rows"]]
        frame_rows = [FrameRow(**{**r, **{k: Times(**r[k]) for k in ("ort", "engine")}})
                      for r in saved.get("frame_rows", [])]
        args.label = args.label or saved["label"]
        if "peak_samples" in saved:
            peak_samples = saved["peak_samples"]
        else:
            # The format before the peak samples: only the full peaks at the start and the end.
            print(f"{args.render}: old format (peak_start / peak_end only, no peak_samples): the peak statistics "
                  "are over those two samples", file=sys.stderr)
            peak_samples = [{"at": "start", "quick": False, **saved["peak_start"]},
                            {"at": "end", "quick": False, **saved["peak_end"]}]
        report = render(args, saved["command"], datetime.datetime.fromisoformat(saved["started"]),
                        datetime.datetime.fromisoformat(saved["finished"]), saved["machine"], saved["versions"],
                        peak_samples, saved["checks"], rows, saved["others_run"],
                        saved.get("frame_checks", []), frame_rows, old_format="peak_samples" not in saved)
        Path(args.out).write_text(report)
        print(f"wrote {args.out} from {args.render}")
        return 0
    if args.quick:
        args.seconds, args.min_iters = 1.0, 8
    workloads = [] if args.frames_only else QUICK_WORKLOADS if args.quick else WORKLOADS
    frame_jobs = [] if args.no_frames else QUICK_FRAME_JOBS if args.quick else FRAME_JOBS
    if args.frame_jobs and not args.no_frames:
        frame_jobs = [(j.split(":")[0], int(j.split(":")[1]) if ":" in j else None) for j in args.frame_jobs.split(",")]
        unknown = {name for name, _ in frame_jobs} - set(FRAME_SPECS)
        if unknown:
            raise SystemExit(f"--frame-jobs: unknown frames {sorted(unknown)} (known: {sorted(FRAME_SPECS)})")
    command = "python benches/compare.py " + shlex.join(sys.argv[1:])
    torch.set_num_interop_threads(1)

    exes = build() if not args.no_build else {
        "engine_times": newest_bench("engine_times"), "frame_times": newest_bench("frame_times"),
        "peak": newest_bench("peak"),
        "transmotion": ROOT / "target/release/transmotion"}
    started = datetime.datetime.now(datetime.timezone.utc)
    run_meter = LoadMeter()
    mach, vers = machine(), versions()
    print("peak (start) ...", flush=True)
    samples = PeakSamples(exes)
    peak_start = samples.take("start", quick=False)
    print("  ", peak_start, flush=True)

    tmp = Path(tempfile.mkdtemp(prefix="transmotion-compare-"))
    prepared = []
    checks = []
    if workloads:
        print("exporting and checking numerics ...", flush=True)
    for preset, counts in workloads:
        model, cfg = load_weights_file(str(weights_path(preset)))
        for n in counts:
            scene = synthetic_scene(cfg, n)
            inputs, origin = normalise_scene(scene, cfg)
            arrays = [np.ascontiguousarray(inputs[CUE_KEYS[c]][None]) for c in cfg.cues]
            t_inputs = {CUE_KEYS[c]: torch.from_numpy(a) for c, a in zip(cfg.cues, arrays)}
            mask = torch.ones(1, n, dtype=torch.bool)
            onnx_path = tmp / f"{preset}-n{n}.onnx"
            export_onnx(model, arrays, onnx_path)
            feeds = {CUE_KEYS[c]: a for c, a in zip(cfg.cues, arrays)}
            with torch.inference_mode():
                p_torch = denormalise(model(t_inputs, mask)[0].numpy(), origin)
            sessions = {t: ort_session(onnx_path, t) for t in THREADS}
            p_ort = denormalise(sessions[1].run(None, feeds)[0][0], origin)
            p_api = run_engine(exes["engine_times"], weights_path(preset), n, 1, 0, 0)["pred"]
            scene_path = tmp / f"{preset}-n{n}.json"
            scene_path.write_text(json.dumps(scene_json(scene, cfg)))
            cli = json.loads(sh([str(exes["transmotion"]), "predict", "--weights", str(weights_path(preset)),
                                 "--input", str(scene_path)]))
            p_cli = np.array(cli["predictions"][0]["trajectory"], dtype=np.float32)
            diffs = {"engine (API) vs PyTorch": float(np.abs(p_api - p_torch).max()),
                     "engine (CLI predict) vs PyTorch": float(np.abs(p_cli - p_torch).max()),
                     "ONNX Runtime vs PyTorch": float(np.abs(p_ort - p_torch).max()),
                     "engine (API) vs ONNX Runtime": float(np.abs(p_api - p_ort).max())}
            checks.append((preset, n, diffs))
            print(f"  {preset} N={n}: " + ", ".join(f"{k} {v:.2e}" for k, v in diffs.items()), flush=True)
            bad = {k: v for k, v in diffs.items() if not v <= TOLERANCE_M}
            if bad:
                print(f"NUMERICAL MISMATCH on {preset} N={n}: {bad} (tolerance {TOLERANCE_M} m)", file=sys.stderr)
                return 1
            prepared.append((preset, n, cfg, model, t_inputs, mask, sessions, feeds))

    rows: list[Row] = []
    for preset, n, cfg, model, t_inputs, mask, sessions, feeds in prepared:
        for threads in THREADS:
            meter = LoadMeter()
            torch.set_num_threads(threads)

            def torch_call():
                with torch.inference_mode():
                    model(t_inputs, mask)

            sess = sessions[threads]

            def ort_call():
                sess.run(None, feeds)

            # Warm-up, and a per-call estimate for the iteration count.
            est = {}
            for name, fn in (("torch", torch_call), ("ort", ort_call)):
                fn()
                t0 = time.perf_counter()
                k = 0
                while k < 3 or (time.perf_counter() - t0 < 0.3 and k < 50):
                    fn()
                    k += 1
                est[name] = (time.perf_counter() - t0) / k
            eng_probe = run_engine(exes["engine_times"], weights_path(preset), n, threads, 5, 3)
            est["engine"] = float(np.median(eng_probe["times"])) / 1e6
            iters = {k: int(min(args.max_iters, max(args.min_iters, args.seconds / v), max(5, args.max_seconds / v)))
                     for k, v in est.items()}
            times = {k: Times() for k in est}
            times["engine"].threads_effective = eng_probe["threads_effective"]
            order = ["torch", "ort", "engine"]
            for r in range(args.rounds):
                for name in order[r % 3:] + order[:r % 3]:
                    chunk = iters[name] // args.rounds + (1 if r < iters[name] % args.rounds else 0)
                    if chunk == 0:
                        continue
                    time.sleep(0.1)  # let the previous one's spinning worker threads go idle
                    if name == "torch":
                        time_calls(torch_call, chunk, times["torch"])
                    elif name == "ort":
                        time_calls(ort_call, chunk, times["ort"])
                    else:
                        warm = max(1, min(10, int(0.2 / max(est["engine"], 1e-6))))
                        e = run_engine(exes["engine_times"], weights_path(preset), n, threads, chunk, warm)
                        times["engine"].us += e["times"]
                        times["engine"].cpu_us += e["cpu_us"]
                        times["engine"].cpu_s += e["cpu_s"]
                        times["engine"].wall_s += e["wall_s"]
                        if e["handoff_ns"] and e["times"]:
                            times["engine"].chunks.append({"median_us": float(np.median(e["times"])),
                                                           "handoff_ns": e["handoff_ns"]})
            row = Row(preset, n, threads, flops(cfg, n), iters, times["torch"], times["ort"], times["engine"],
                      meter.others_cores())
            rows.append(row)
            print(f"  {preset:4} N={n:<3} t={threads}: torch {row.torch.median():10.1f} us  ort {row.ort.median():10.1f}"
                  f" us  engine {row.engine.median():10.1f} us (ran {row.engine.threads_effective} thread(s))"
                  f"  iters {iters}  others {row.others_cores:.2f} cores", flush=True)
        samples.take(f"{preset} N={n}")

    frame_checks, frame_rows = [], []
    if frame_jobs:
        measured = measure_frames(args, exes, tmp, frame_jobs, samples)
        if measured is None:
            return 1
        frame_checks, frame_rows = measured

    print("peak (end) ...", flush=True)
    peak_end = samples.take("end", quick=False)
    print("  ", peak_end, flush=True)
    finished = datetime.datetime.now(datetime.timezone.utc)
    others_run = run_meter.others_cores()
    saved = {"command": command, "label": args.label, "started": started.isoformat(), "finished": finished.isoformat(),
             "machine": mach, "versions": vers, "peak_start": peak_start, "peak_end": peak_end,
             "peak_samples": samples.samples, "peak_stats": peak_stats(samples.samples), "checks": checks,
             "rows": [dataclasses.asdict(r) for r in rows], "others_run": others_run,
             "frame_checks": frame_checks, "frame_rows": [dataclasses.asdict(r) for r in frame_rows]}
    json_path = Path(args.json) if args.json else Path(args.out).with_suffix(".json")
    json_path.parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    json_path.write_text(json.dumps(saved))
    print(f"wrote {json_path}")
    report = render(args, command, started, finished, mach, vers, samples.samples, checks, rows, others_run,
                    frame_checks, frame_rows)
    Path(args.out).write_text(report)
    print(f"wrote {args.out}")
    return 0


# ---------------------------------------------------------------- the report

def sample_peak(p: dict, threads: int) -> float:
    """One sample's fp32 GEMM peak on `threads` threads: the faster of faer and torch.mm in that sample."""
    return max(p[f"gemm_{threads}t_gflops"], p[f"torch_{threads}t_gflops"])


def sample_cpu_peak(p: dict) -> float:
    """One sample's 1-thread GEMM rate over on-CPU time (the faster of faer and torch.mm)."""
    return max(p.get(k, 0.0) for k in ("gemm_1t_cpu_gflops", "torch_1t_cpu_gflops"))


def spread(values: list[float]) -> dict:
    return {"n": len(values), "min": min(values), "median": float(np.median(values)), "max": max(values)}


def peak_stats(samples: list[dict]) -> dict:
    """min / median / max / n over the samples: per thread count ("1t", "2t") and on-CPU ("1t_cpu").
    The limit uses the median."""
    return {"1t": spread([sample_peak(p, 1) for p in samples]), "2t": spread([sample_peak(p, 2) for p in samples]),
            "1t_cpu": spread([sample_cpu_peak(p) for p in samples])}


def render(args, command, started, finished, mach, vers, samples, checks, rows, others_run,
           frame_checks=(), frame_rows=(), old_format=False) -> str:
    ps, pe = samples[0], samples[-1]
    stats = peak_stats(samples)
    peak1, peak2 = stats["1t"]["median"], stats["2t"]["median"]
    peaks = {1: peak1, 2: peak2}
    peak_cpu = stats["1t_cpu"]["median"]
    wired = all(r.engine.threads_effective == r.threads for r in rows)
    L = []
    L.append("# Benchmarks: transmotion vs PyTorch eager vs ONNX Runtime\n" if rows else
             "# Benchmarks: the all-agent job, transmotion vs ONNX Runtime\n")
    if args.label:
        L.append(f"> {args.label}\n")
    L.append(f"One run of `{command}` ({started:%Y-%m-%d %H:%M} to {finished:%H:%M} UTC), all numbers from that "
             "run on this machine. Generated by `benches/compare.py`; do not edit by hand.\n")
    if others_run >= 0.1:
        L.append("**Read with care: the machine is shared.** It has 2 cores, and other processes ran "
                 f"during the measurement: they used {others_run:.2f} cores on average over the whole run "
                 "(per row in the last column of the tables). Absolute times and GFLOPS are therefore pessimistic "
                 "and noisy; the ratios between the three implementations are more meaningful, because their "
                 "chunks were interleaved in time, but compare only within this one run.\n")
    else:
        L.append(f"The machine is shared, but it was idle during this run: other processes used {others_run:.2f} "
                 "cores on average (per row in the last column of the tables). Compare only within one run: "
                 "another run on a loaded machine is not comparable.\n")
    if not wired:
        L.append("**The engine has no 2-thread session yet** (the persistent pool is not merged): every engine "
                 "number in the `t=2` rows ran on **1 thread**, while PyTorch and ONNX Runtime used 2. Those rows "
                 "are marked `(1t)`.\n")
    L.append("## Reproduce\n")
    L.append("```sh\nbash converter/setup_venv.sh            # .venv with torch, onnx, onnxruntime (pinned)\n"
             ".venv/bin/python benches/compare.py       # builds, checks, measures, writes BENCHMARKS.md\n"
             "cargo bench --bench workloads             # criterion: every workload through the Rust API\n"
             "cargo bench --bench kernels               # criterion: fused kernels vs unfused baselines\n"
             ".venv/bin/python benches/compare.py --frames-only   # the all-agent job alone: BENCHMARKS-frames.md\n"
             "cargo bench --bench frames                # criterion: the all-agent job (real frames, synthetic)\n```\n")
    L.append("## Machine\n")
    L.append("| | |\n|---|---|")
    for k, v in mach.items():
        L.append(f"| {k} | {v} |")
    L.append("")
    L.append("Note: issue 5 assumed a Xeon with about 155 GFLOPS per core; this machine is an AMD EPYC VM (lscpu "
             "above), whose AVX-512 runs on 256-bit FMA units: its per-core fp32 peak is far lower, as measured "
             "below.\n")
    L.append("## Software\n")
    L.append("| | |\n|---|---|")
    for k, v in vers.items():
        L.append(f"| {k} | {v} |")
    L.append("")
    L.append("## Measured peak (fp32)\n")
    L.append("`benches/peak.rs` (a 1536³ GEMM through the engine's own faer GEMM, sequential, best of 8; a "
             "register-only FMA loop, 12 independent accumulators) and `torch.mm` 1536³ (best of 6), each on 1 "
             "thread and on 2 threads, at the start and at the end of the run. For 2 threads, `peak.rs` runs two "
             "independent problems at once, one per core.\n")
    L.append("| GFLOPS | 1 thread (start) | 1 thread (end) | 2 threads (start) | 2 threads (end) |")
    L.append("|---|---|---|---|---|")
    for name, key in (("GEMM, faer (engine's GEMM)", "gemm"), ("GEMM, torch.mm", "torch"), ("FMA loop", "fma")):
        L.append(f"| {name} | {ps[f'{key}_1t_gflops']:.1f} | {pe[f'{key}_1t_gflops']:.1f} | "
                 f"{ps[f'{key}_2t_gflops']:.1f} | {pe[f'{key}_2t_gflops']:.1f} |")
    for name, key in (("GEMM on-CPU time, faer", "gemm"), ("GEMM on-CPU time, torch.mm", "torch")):
        L.append(f"| {name} | {ps[f'{key}_1t_cpu_gflops']:.1f} | {pe[f'{key}_1t_cpu_gflops']:.1f} | — | — |")
    L.append("")
    L.append("The host's speed swings during a run, so the peak is sampled throughout it: the full measurement "
             "above at the start and at the end, and between them a quick sample (`peak --quick`: faer best of 3 "
             "on 1 and on 2 threads and over on-CPU time; `torch.mm` best of 3) after every workload (both thread "
             "counts) and every all-agent job. A sample's peak for a thread count is the faster of faer and "
             "`torch.mm` in that sample; the spread over the samples:\n")
    if old_format:
        L.append("*(Rendered from a JSON of the format before the peak samples: only the start and end samples "
                 "exist, and the median is over those two.)*\n")
    L.append("| peak samples, GFLOPS | samples | min | median | max | max / min |")
    L.append("|---|---|---|---|---|---|")
    for name, key in (("GEMM, 1 thread", "1t"), ("GEMM, 2 threads", "2t"), ("GEMM on-CPU time, 1 thread", "1t_cpu")):
        st = stats[key]
        L.append(f"| {name} | {st['n']} | {st['min']:.1f} | **{st['median']:.1f}** | {st['max']:.1f} | "
                 f"{st['max'] / st['min']:.2f} |" if st["min"] > 0 else f"| {name} | {st['n']} | — | — | — | — |")
    L.append("")
    L.append("<details><summary>every sample</summary>\n")
    L.append("| # | after | s into the run | kind | faer 1t | torch 1t | faer 2t | torch 2t | on-CPU 1t |")
    L.append("|---|---|---|---|---|---|---|---|---|")
    for i, p in enumerate(samples):
        t_s = f"{p['t_s']:.0f}" if "t_s" in p else "—"
        L.append(f"| {i + 1} | {p['at']} | {t_s} | {'quick' if p['quick'] else 'full'} | "
                 f"{p['gemm_1t_gflops']:.1f} | {p['torch_1t_gflops']:.1f} | {p['gemm_2t_gflops']:.1f} | "
                 f"{p['torch_2t_gflops']:.1f} | {sample_cpu_peak(p):.1f} |")
    L.append("\n</details>\n")
    L.append(f"**Measured peak used below: {peak1:.1f} GFLOPS on 1 thread, {peak2:.1f} GFLOPS on 2 threads**: "
             f"the **median** over the {stats['1t']['n']} samples of that thread count (not the best one: a "
             "limit from the single fastest sample is not repeatable on this host). \"% of peak\" and the "
             "limit ratio use it. Under the shared load it is below the machine's undisturbed peak, so "
             "\"% of peak\" is relative to what the machine typically delivered during this run; a row can exceed "
             "100% when it ran in a faster spell than the median sample.\n")
    # Which of the two peak lines is the limit here: the GEMM is the achievable rate (it is what the limit
    # ratio uses); the register-only FMA loop says whether that GEMM is held back by the FMA ports or by
    # the loads and caches on this CPU.
    fma1 = max(ps["fma_1t_gflops"], pe["fma_1t_gflops"])
    gemm_share = max(ps["gemm_1t_gflops"], pe["gemm_1t_gflops"], ps["torch_1t_gflops"], pe["torch_1t_gflops"]) / fma1 \
        if fma1 > 0 else float("nan")
    bound = ("the FMA ports: a large GEMM keeps them nearly as busy as a loop with no loads at all"
             if gemm_share >= 0.85 else
             "the loads and caches rather than the FMA ports: no GEMM here keeps the FMA units as busy as the "
             "register-only loop")
    L.append(f"**Which line is the limit on this CPU:** the GEMM peak (above, median of the samples). The best "
             f"1-thread GEMM sample reaches {100 * gemm_share:.0f}% of the register-only FMA loop "
             f"({fma1:.1f} GFLOPS), so what bounds a large product here is {bound}. The FMA loop is an upper "
             "bound no product with operands in memory reaches; the limit ratios use the GEMM.\n")
    L.append(f"**On-CPU peak: {peak_cpu:.1f} GFLOPS on 1 thread** (median of the samples): the same GEMMs over the "
             "calling thread's "
             "on-CPU time (`CLOCK_THREAD_CPUTIME_ID`), which leaves out the time the thread waited for a core "
             "that another process held. It is the best estimate here of an undisturbed core, and the reference "
             "of the on-CPU table below.\n")
    if checks:
        L.append("## Numerical agreement (same scene, world coordinates, max abs diff in metres)\n")
        L.append(f"Tolerance {TOLERANCE_M} m; the script aborts above it.\n")
        names = list(checks[0][2])
        L.append("| workload | " + " | ".join(names) + " |")
        L.append("|---|" + "---|" * len(names))
        for preset, n, diffs in checks:
            L.append(f"| {preset} N={n} | " + " | ".join(f"{diffs[k]:.1e}" for k in names) + " |")
        L.append("")
    L.append("## FLOPs\n")
    L.append("2 × multiply-adds of every GEMM of the computation the engine does (docs/model.md §10, with the exact "
             "last-layer pruning). D = 128, F = 1024, S tokens per agent, T = T_obs + T_pred, N agents, "
             "L_cmt = 6, L_st = 3:\n")
    L.append("```text\nlayer(r, q) = 2·r·D·2D          K, V projections of all r rows\n"
             "            + 2·q·D·D           Q projection of the q query rows\n"
             "            + 2·q·r·D + 2·q·r·D Q·Kᵀ and P·V (all heads)\n"
             "            + 2·q·D·D           out-projection\n"
             "            + 2·q·D·F·2         FF1 and FF2\n"
             "embed       = Σ_cues 2·tokens·channels·D   (per agent)\n"
             "FLOPs = N·embed + N·((L_cmt−1)·layer(S, S) + layer(S, T))\n"
             "      + (L_st−1)·layer(N·T, N·T) + layer(N·T, T_pred) + 2·T_pred·D·2\n```\n\n"
             "The last CMT layer computes only each agent's T trajectory rows (the ones the ST reads), the last "
             "ST layer only the primary's T_pred rows of the predicted frames (the ones the head reads); keys "
             "and values still come from every row.\n")
    L.append("The all-agent job (one scene per primary of a frame, scene i with N_i agents) is one forward per "
             "primary: FLOPs(job) = Σ_i FLOPs(N_i), with the sizes of its model (the shipped ETH-UCY models: "
             "D = 64, F = 256, L_cmt = L_st = 2, traj only, S = T = 20, T_pred = 12).\n")
    L.append("Excluded: softmax (max, exp, sum, divide), layer norm, bias / residual / table adds, ReLU, "
             "the 1/sqrt(d_h) scaling and the scene normalisation. PyTorch and ONNX Runtime do more work than "
             "this (no last-layer pruning); GFLOPS are given for the engine only.\n")
    if rows:
        L.append("## Results\n")
        L.append("Median and p99 of single predictions (batch of one scene, every cue of the model), in µs. "
                 "Speed-up = other's median / engine's median (> 1: the engine is faster). GFLOPS = FLOPs / engine "
                 "median; % peak against the measured peak of that thread count; limit ratio = engine median / "
                 "(FLOPs / peak) (goal ≤ 1.25), peak = the median of the peak samples. Jitter = engine p99 / median. Cores = CPU time / wall time of each "
                 "implementation's chunks (the engine's includes its process start and warm-up). Iterations per "
                 "implementation in `iters` (torch/ort/engine); with few iterations p99 is close to the maximum.\n")
        for preset in dict.fromkeys(r.preset for r in rows):
            L.append(f"### {PRESET_LABEL[preset]}\n")
            L.append("| N | t | MFLOP | PyTorch med / p99 | ORT med / p99 | engine med / p99 | vs PyTorch | vs ORT | "
                     "GFLOPS | % peak | limit ratio | jitter | cores torch/ort/engine | iters | others' load |")
            L.append("|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|")
            for r in (r for r in rows if r.preset == preset):
                e, tt, o = r.engine, r.torch, r.ort
                tag = "" if e.threads_effective == r.threads else " (1t)"
                gf = r.flops / e.median() / 1e3
                pk = peaks[r.threads]
                limit = e.median() / (r.flops / pk / 1e3)
                L.append(f"| {r.n} | {r.threads} | {r.flops / 1e6:.1f} | {tt.median():.0f} / {tt.p99():.0f} | "
                         f"{o.median():.0f} / {o.p99():.0f} | {e.median():.0f} / {e.p99():.0f}{tag} | "
                         f"{tt.median() / e.median():.2f}x | {o.median() / e.median():.2f}x | {gf:.1f} | "
                         f"{100 * gf / pk:.0f}% | {limit:.2f} | {e.p99() / e.median():.2f} | "
                         f"{tt.cores():.1f}/{o.cores():.1f}/{e.cores():.1f} | "
                         f"{r.iters['torch']}/{r.iters['ort']}/{r.iters['engine']} | {r.others_cores:.2f} cores |")
            L.append("")
        by = {(r.preset, r.n, r.threads): r for r in rows}
        pairs = [(by[k], by[(k[0], k[1], 2)]) for k in by if k[2] == 1 and (k[0], k[1], 2) in by]
        if pairs:
            L.append("### Scaling from 1 to 2 threads\n")
            L.append("Each implementation's 1-thread median / its own 2-thread median (> 1: the second thread helped; "
                     "2.0 would be perfect scaling). With the second core busy (others' load), values below 1 "
                     "show how a runtime copes with oversubscription.\n")
            L.append("| workload | PyTorch | ORT | engine |")
            L.append("|---|---|---|---|")
            for a, b in pairs:
                L.append(f"| {a.preset} N={a.n} | {a.torch.median() / b.torch.median():.2f} | "
                         f"{a.ort.median() / b.ort.median():.2f} | {a.engine.median() / b.engine.median():.2f} |")
            L.append("")
        L += render_handoff(rows, peaks)
        L.append("### 1 thread, on-CPU time\n")
        L.append("The same 1-thread runs, each call timed by the calling thread's on-CPU time instead of the wall "
                 "clock (PyTorch and ONNX Runtime on 1 intra-op thread run in the calling thread). This takes out "
                 "the waiting for a core that the other users of this machine hold (time-slicing), not the cache "
                 "and memory-bandwidth interference; it is the closest this shared machine gets to an undisturbed "
                 "measurement. % peak and limit ratio against the on-CPU peak "
                 f"({peak_cpu:.1f} GFLOPS).\n")
        L.append("| workload | MFLOP | PyTorch med | ORT med | engine med / p99 | vs PyTorch | vs ORT | GFLOPS | "
                 "% peak | limit ratio | jitter |")
        L.append("|---|---|---|---|---|---|---|---|---|---|---|")
        for r in (r for r in rows if r.threads == 1):
            e, tt, o = r.engine, r.torch, r.ort
            gf = r.flops / e.cpu_median() / 1e3
            L.append(f"| {r.preset} N={r.n} | {r.flops / 1e6:.1f} | {tt.cpu_median():.0f} | {o.cpu_median():.0f} | "
                     f"{e.cpu_median():.0f} / {e.cpu_p99():.0f} | {tt.cpu_median() / e.cpu_median():.2f}x | "
                     f"{o.cpu_median() / e.cpu_median():.2f}x | {gf:.1f} | {100 * gf / peak_cpu:.0f}% | "
                     f"{peak_cpu / gf:.2f} | {e.cpu_p99() / e.cpu_median():.2f} |")
        L.append("")
        L.append("## Goals (issue 5), from this run\n")
        L.append("Wall-clock medians, as the issue states the goals; each with the on-CPU figure (1 thread) where "
                 "it applies.\n")
        L.extend(goals(rows, peaks, wired, peak_cpu))
        L.append("")
    L.extend(render_frames(frame_checks, frame_rows, peaks))
    if args.notes:
        L.append("## Notes\n")
        L.append(Path(args.notes).read_text().strip() + "\n")
    return "\n".join(L)


def render_handoff(rows: list[Row], peaks: dict) -> list[str]:
    """The 2-thread rows chunk by chunk, each with the round trip between two spinning threads that
    engine_times measured just before and after it (benches/common handoff_ns)."""
    multi = [r for r in rows if r.threads > 1 and r.engine.chunks]
    if not multi:
        return []
    L = ["### 2-thread rows, chunk by chunk, and the cores' hand-off\n",
         "A 2-thread prediction hands its work between the two threads at every step of every layer (seven "
         "a layer for short layers). How long one hand-off takes depends on where the host placed the two "
         "cores: `engine_times` measures the round trip between two spinning threads (set a flag, wait for the "
         "answer) just before each engine chunk and just after it. Each chunk below is its median (µs), its "
         "limit ratio, and the two round trips (ns). The row's median and limit ratio above pool every chunk; "
         "this table only says which chunks ran with the cores far apart (benches/notes.md, \"Issue 17, "
         "seventh session\").\n",
         "| workload | t | chunks: median µs (limit ratio) [hand-off ns before / after] |",
         "|---|---|---|"]
    for r in multi:
        ideal = r.flops / peaks[r.threads] / 1e3
        cells = [f"{c['median_us']:.0f} ({c['median_us'] / ideal:.2f}) [{' / '.join(f'{h:.0f}' for h in c['handoff_ns'])}]"
                 for c in r.engine.chunks]
        L.append(f"| {r.preset} N={r.n} | {r.threads} | {'; '.join(cells)} |")
    L.append("")
    return L


def goals(rows: list[Row], peaks: dict, wired: bool, peak_cpu: float) -> list[str]:
    by = {(r.preset, r.n, r.threads): r for r in rows}
    out = []

    def speedup(r):
        return r.ort.median() / r.engine.median()

    def verdict(ok):
        return "**met**" if ok else "**not met**"

    g1 = [by[k] for k in (("jrdb", 1, 1), ("jta", 1, 1)) if k in by]
    if g1:
        parts = [f"{r.preset} {speedup(r):.2f}x" for r in g1]
        ok = all(speedup(r) >= 1.7 for r in g1)
        worst = min(speedup(r) for r in g1)
        out.append(f"- **N = 1, 1 thread, ≥ 1.7x faster than ORT**: {', '.join(parts)}: {verdict(ok)}"
                   + ("" if ok else f" (worst {worst:.2f}x, {1.7 / worst:.2f}x short)") + ". On-CPU: "
                   + ", ".join(f"{r.preset} {r.ort.cpu_median() / r.engine.cpu_median():.2f}x" for r in g1) + ".")
    g2 = [by[k] for k in (("jrdb", 16, 2), ("jta", 16, 2)) if k in by]
    if g2:
        parts = [f"{r.preset} {speedup(r):.2f}x" for r in g2]
        ok = all(speedup(r) >= 2.0 for r in g2)
        worst = min(speedup(r) for r in g2)
        note = "" if wired else " (engine on 1 thread: no 2-thread session yet; ORT on 2)"
        out.append(f"- **N = 16, 2 threads, ≥ 2x faster than ORT**: {', '.join(parts)}{note}: {verdict(ok)}"
                   + ("" if ok else f" (worst {worst:.2f}x, {2.0 / worst:.2f}x short)") + ".")
    limits = [(r.engine.median() / (r.flops / peaks[r.threads] / 1e3), r) for r in rows]
    bad = sorted((x for x in limits if x[0] > 1.25), key=lambda x: -x[0])
    worst, wr = max(limits, key=lambda x: x[0])
    out.append(f"- **Every workload within 1.25x of FLOPs / measured peak** (median of the peak samples): {len(limits) - len(bad)} of "
               f"{len(limits)} within; {verdict(not bad)}. Worst: {wr.preset} N={wr.n} t={wr.threads} at "
               f"{worst:.2f}x" + (f" ({worst / 1.25:.2f}x over the goal)" if bad else "") + ". Misses: "
               + (", ".join(f"{r.preset} N={r.n} t={r.threads} {x:.2f}x" for x, r in bad) if bad else "none") + ".")
    # Issue 17's goal: 1-thread rows within 1.25x of the limit, rows on more threads within 1.4x.
    bound = {r.threads: (1.25 if r.threads == 1 else 1.4) for r in rows}
    miss17 = [(x, r) for x, r in limits if x > bound[r.threads]]
    out.append(f"- **Issue 17: 1-thread rows within 1.25x, 2-thread rows within 1.4x of the limit**: "
               f"{len(limits) - len(miss17)} of {len(limits)} within; {verdict(not miss17)}. Misses: "
               + (", ".join(f"{r.preset} N={r.n} t={r.threads} {x:.2f}x" for x, r in miss17) if miss17 else "none")
               + ". The 2-thread rows depend on where the host put the two cores (the chunk-by-chunk table).")
    cpu_lim = [(peak_cpu * r.engine.cpu_median() / (r.flops / 1e3), r) for r in rows if r.threads == 1]
    if cpu_lim:
        cw, cwr = max(cpu_lim, key=lambda x: x[0])
        cb, cbr = min(cpu_lim, key=lambda x: x[0])
        n_ok = sum(x <= 1.25 for x, _ in cpu_lim)
        out.append(f"  On-CPU, 1 thread (against {peak_cpu:.1f} GFLOPS): {n_ok} of {len(cpu_lim)} within 1.25x; "
                   f"best {cbr.preset} N={cbr.n} {cb:.2f}x, worst {cwr.preset} N={cwr.n} {cw:.2f}x.")
    jit = [(r.engine.p99() / r.engine.median(), r) for r in rows if r.threads == 1]
    badj = [x for x in jit if x[0] > 1.15]
    wj, wjr = max(jit, key=lambda x: x[0])
    out.append(f"- **p99 within 1.15x of the median on 1 thread**: {len(jit) - len(badj)} of {len(jit)} within; "
               f"{verdict(not badj)}. Worst: {wjr.preset} N={wjr.n} at {wj:.2f}. Misses: "
               + (", ".join(f"{r.preset} N={r.n} {x:.2f}" for x, r in badj) if badj else "none")
               + ". On a shared machine, p99 mostly measures the other users' load (see the last column).")
    cj = [(r.engine.cpu_p99() / r.engine.cpu_median(), r) for r in rows if r.threads == 1 and r.engine.cpu_us]
    if cj:
        cw, cwr = max(cj, key=lambda x: x[0])
        out.append(f"  On-CPU: {sum(x <= 1.15 for x, _ in cj)} of {len(cj)} within 1.15; worst {cwr.preset} "
                   f"N={cwr.n} at {cw:.2f}.")
    return out


if __name__ == "__main__":
    sys.exit(main())
