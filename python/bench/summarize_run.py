#!/usr/bin/env python3
"""One `coalition train` run summarised as `sb3_baseline.py` reports its own (the Coalition rows
of BENCHMARKS.md's SB3 table): env steps/s over the training iterations (their times from
`charts/SPS`), seconds and env steps to ≥ 95 % training completion (the mean of the last 5
iterations' completion first ≥ 0.95), training completion over the last 20 % of iterations,
and the deterministic completion of a `coalition eval --json` file.

    python python/bench/summarize_run.py RUN_DIR EVAL_JSON WALL_S ALGORITHM SEED THREADS
"""

from __future__ import annotations

import json
import sys

COMPLETION_TARGET = 0.95
WINDOW = 5


def main() -> None:
    run, eval_file, wall, algorithm, seed, threads = sys.argv[1:7]
    series: dict[str, list[tuple[int, float]]] = {}
    with open(f"{run}/metrics.jsonl") as f:
        for line in f:
            r = json.loads(line)
            series.setdefault(r["key"], []).append((r["step"], r["value"]))
    completion = series.get("charts/completion_rate", [])
    sps = dict(series.get("charts/SPS", []))
    # Each iteration took (its env steps) / (its SPS) seconds.
    elapsed, total, prev = {}, 0.0, 0
    for step in sorted(sps):
        total += (step - prev) / sps[step]
        elapsed[step], prev = total, step
    values = [v for _, v in completion]
    hit = next(
        (
            completion[i][0]
            for i in range(WINDOW - 1, len(values))
            if sum(values[i - WINDOW + 1 : i + 1]) / WINDOW >= COMPLETION_TARGET
        ),
        None,
    )
    last = values[int(len(values) * 0.8) :]
    with open(eval_file) as f:
        ev = json.load(f)
    print(json.dumps({
        "baseline": f"coalition {algorithm}",
        "seed": int(seed),
        "threads": int(threads),
        "env_steps": prev,
        "wall_s": float(wall),
        "env_steps_per_s_training": prev / total if total else None,
        "seconds_to_95": elapsed.get(hit) if hit is not None else None,
        "env_steps_to_95": hit,
        "training_completion_last_20pct": sum(last) / len(last) if last else None,
        "eval": {"completion_rate": ev["completion_rate"], "mean_steps": ev["mean_steps"]},
    }))


if __name__ == "__main__":
    main()
