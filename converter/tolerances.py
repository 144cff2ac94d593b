"""The named tolerances of the Python side, each with its reason, in one place.

A float PyTorch computes on this machine is never compared bit for bit with one
stored from another machine: PyTorch picks its CPU kernels (ATen's capability,
DEFAULT / AVX2 / AVX512, and MKL's and oneDNN's own code paths) by the CPU it
runs on, and they round differently.  The committed fixtures
(`tests/fixtures/`) record in their `writer_*` metadata which machine and
library versions wrote them.

A value passes when |fresh - reference| <= abs + rel * |reference|, as in the
Rust golden tests (tests/common/mod.rs).  "Measured" below is the worst
difference over every committed fixture, between the three kernel sets
available when these were set: the writer of the fixtures as committed before
they recorded it (by the project's history a Zen 4, whose PyTorch runs its
AVX-512 kernels), and a Zen 3 regenerating them with ATEN_CPU_CAPABILITY=avx2
and =default.  Each
tolerance leaves a margin of about 3x-6x over that, and each stays below what
a change of 1e-4 to a single weight of the fixture recipe does to the values it
covers (converter/tests/test_fixtures.py checks this with a perturbed recipe).

Exact (EXACT): everything that does not come out of a PyTorch kernel: the
scenes (numpy float64 arithmetic rounded once to float32; identical under
numpy's baseline and AVX2 dispatch and on the AVX-512 writer), the normalised
inputs (IEEE float64 subtraction and multiplication, then one rounding),
masks, tensor names, shapes, dtypes, metadata (except the writer's own
description), and the converter's output for a given state dict (its table
renormalisation gave the same bytes under every capability).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Tolerance:
    """|fresh - reference| <= abs + rel * |reference|."""

    name: str
    abs: float
    rel: float
    reason: str

    def bound(self, reference: np.ndarray) -> np.ndarray:
        return self.abs + self.rel * np.abs(np.asarray(reference, dtype=np.float64))


EXACT = Tolerance("EXACT", 0.0, 0.0, "not computed by a PyTorch kernel: the same bits on every machine")

WEIGHTS = Tolerance(
    "WEIGHTS", 5e-6, 1e-6,
    "PyTorch's default init of the fixture models: uniform_ rounds its scale-and-shift with or without FMA "
    "depending on the kernel build, normal_ (embedding tables) computes Box-Muller with the vectorised or the "
    "scalar log and cos; an error of about one float32 step of the angle 2*pi*u, times the radius (<= 5.5), "
    "bounds it near 3e-6 absolute. Measured 1.7e-6 (a raw table of a checkpoint, |w| 4.0)",
)

ACTIVATIONS = Tolerance(
    "ACTIVATIONS", 1e-5, 1e-6,
    "token embeddings and the CMT / ST layer outputs: float32 GEMMs, softmax and layer norms whose summation "
    "order follows the kernel's vector width, compounding over up to 6 + 3 layers. Measured 3.8e-6 "
    "(|x| 38, an embedding) and 3.0e-6 (|x| 9.7, cmt_out)",
)

PREDICTION = Tolerance(
    "PREDICTION", 1e-5, 2.0 ** -23,
    "predictions, normalised and in world coordinates: the activations' rounding through the output layer, "
    "and in world coordinates one more float32 rounding after adding the origin (the rel term, one float32 "
    "step of the value; 1.9e-6 at 16-32 m). Measured 1.9e-6",
)

ATTENTION = Tolerance(
    "ATTENTION", 1e-6, 1e-5,
    "per-head attention probabilities (softmax rows in [0, 1]) recomputed from the activations; the "
    "differences are relative to the probability (every one below 1e-5 * p). Measured 2.9e-7 (p 0.07)",
)

BATCH = Tolerance(
    "BATCH", 1e-5, 0.0,
    "one machine: a scene's normalised prediction in a padded batch vs alone; padded keys change the length "
    "of the ST's attention reductions, hence their rounding. Measured about 6e-7",
)

#: BATCH's bound as the fixture writer asserts it (normalised units).
BATCH_TOLERANCE = BATCH.abs

BATCH_WORLD = Tolerance(
    "BATCH_WORLD", BATCH.abs + 4e-6, 0.0,
    "BATCH after denormalising both sides: each adds a float32 rounding at world coordinates up to 32 m "
    "(spacing 3.8e-6)",
)

ALL = (EXACT, WEIGHTS, ACTIVATIONS, PREDICTION, ATTENTION, BATCH, BATCH_WORLD)


def check(what: str, fresh: np.ndarray, reference: np.ndarray, tol: Tolerance) -> tuple[str | None, float, float]:
    """(problem or None, worst |difference|, worst difference / bound) of `fresh` against `reference`.

    Shapes and dtypes must be equal.  NaN must sit at the same places in both.
    EXACT, and every non-float dtype, compare the bits.
    """
    fresh, reference = np.asarray(fresh), np.asarray(reference)
    if fresh.shape != reference.shape or fresh.dtype != reference.dtype:
        return (f"{what}: {fresh.dtype} {list(fresh.shape)} here, {reference.dtype} {list(reference.shape)} in "
                f"the reference"), np.inf, np.inf
    if tol is EXACT or not np.issubdtype(fresh.dtype, np.floating):
        if fresh.tobytes() == reference.tobytes():
            return None, 0.0, 0.0
        size = fresh.dtype.itemsize
        a, b = np.frombuffer(fresh.tobytes(), np.uint8), np.frombuffer(reference.tobytes(), np.uint8)
        bad = np.unique(np.flatnonzero(a != b) // size)
        i = int(bad[0]) if bad.size else 0
        return (f"{what}: {bad.size} of {fresh.size} values differ, must be exact ({tol.reason}); first at [{i}]: "
                f"{fresh.ravel()[i].item()!r} here, {reference.ravel()[i].item()!r} in the reference"), np.inf, np.inf
    f, r = fresh.astype(np.float64).ravel(), reference.astype(np.float64).ravel()
    nan_f, nan_r = np.isnan(f), np.isnan(r)
    if not np.array_equal(nan_f, nan_r):
        i = int(np.flatnonzero(nan_f != nan_r)[0])
        return f"{what}: NaN at [{i}] in one only ({f[i]:.9g} here, {r[i]:.9g} in the reference)", np.inf, np.inf
    if not f.size:
        return None, 0.0, 0.0
    with np.errstate(invalid="ignore"):  # inf - inf: equal values count 0, so do NaN pairs
        diff = np.where((f == r) | nan_f, 0.0, np.abs(f - r))
    bound = tol.bound(np.where(np.isfinite(r), r, 0.0))
    if fresh.dtype.itemsize < 4:  # stored narrower than float32: one more rounding, one step of that type
        bound = bound + np.spacing(np.abs(r).astype(fresh.dtype)).astype(np.float64)
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = np.where(diff > 0, diff / bound, 0.0)
    worst = int(np.argmax(diff))
    bad = int((diff > bound).sum())
    if bad:
        j = int(np.argmax(ratio))
        return (f"{what}: {bad} of {f.size} values outside {tol.name} (abs {tol.abs:g}, rel {tol.rel:g}); worst "
                f"|diff| {diff[j]:.3e} = {ratio[j]:.1f}x the bound at [{j}] ({f[j]:.9g} here, {r[j]:.9g} in the "
                f"reference)"), float(diff[worst]), float(ratio.max())
    return None, float(diff[worst]), float(ratio.max())
