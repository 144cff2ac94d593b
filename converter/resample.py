"""ETH-UCY recordings read at a multiple of their frame interval, written as ETH-UCY txt files.

    python converter/resample.py --step S IN OUT

IN is an ETH-UCY ``*.txt`` file or a folder of them; OUT is a folder (made if missing). For each
file ``NAME.txt`` and each offset o < S, ``OUT/NAME@S.o.txt`` holds the lines of every S-th
distinct frame starting at the o-th, unchanged. That is the reading ``train.frame_steps`` adds to
training (``data.frame_step_offsets``): the same scenes, their walkers covering S times the
ground per frame among their real neighbours. ``transmotion eval --data OUT`` then scores a model
on it; weights/README.md (R26) uses validation read at step 2 as half of each fold's score.
The last line printed is ``files=<n> lines=<n>``.
"""

from __future__ import annotations

import argparse
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

import data as D  # noqa: E402


def resample(src: str, out_dir: str, step: int) -> tuple[list[str], int]:
    """Write every ``NAME@step.o.txt`` of the txt files of ``src`` into ``out_dir``; the paths
    and the number of lines written."""
    if step < 2:
        raise ValueError(f"--step must be an integer >= 2 (1 is the recording itself), got {step}")
    files = D.txt_files(src)
    bad = [f for f in files if not f.endswith(".txt")]
    if bad:
        raise ValueError(f"{bad[0]}: not an ETH-UCY .txt file")
    os.makedirs(out_dir, exist_ok=True)
    written, n_lines = [], 0
    for f in files:
        with open(f) as fh:
            lines = [ln for ln in fh if ln.split()]
        offset = D.frame_step_offsets(D.read_txt(f)[:, 0], step)  # read_txt checks every line
        stem = os.path.basename(f)[:-len(".txt")]
        for o in range(step):
            path = os.path.join(out_dir, f"{stem}@{step}.{o}.txt")
            mine = [ln if ln.endswith("\n") else ln + "\n" for ln, k in zip(lines, offset) if k == o]
            with open(path, "w") as out:
                out.writelines(mine)
            written.append(path)
            n_lines += len(mine)
    return written, n_lines


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--step", type=int, required=True, help="read every STEP-th distinct frame (>= 2)")
    ap.add_argument("src", help="an ETH-UCY .txt file or a folder of them")
    ap.add_argument("out", help="the folder to write NAME@STEP.O.txt into")
    args = ap.parse_args(argv)
    try:
        paths, n_lines = resample(args.src, args.out, args.step)
    except (ValueError, OSError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print(f"files={len(paths)} lines={n_lines}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
