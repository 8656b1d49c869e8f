"""Recording throughput: demos per minute with 1 and 2 workers, and the speed-up.

    python -m bench.bench_record [--task plug] [--episodes 6] [--quick/--no-quick]

Runs record.py's own attempt loop (same seeds for both worker counts), so the two runs record
the same demos and the ratio is the parallel speed-up alone.
"""
import shutil
import tempfile
import time
from pathlib import Path

import typer
from typer.testing import CliRunner

import record
from data.store import EpisodeStore


def main(task: str = "plug", episodes: int = 6, quick: bool = True):
    tmp = Path(tempfile.mkdtemp())
    rates = {}
    try:
        for workers in (1, 2):
            out = tmp / f"w{workers}.zarr"
            args = ["--task", task, "--episodes", str(episodes), "--workers", str(workers), "--out", str(out)]
            tic = time.perf_counter()
            result = CliRunner().invoke(record.app, args + (["--quick"] if quick else []))
            wall = time.perf_counter() - tic
            if result.exit_code:
                raise SystemExit(result.output)
            attempts = EpisodeStore.open(out).attrs["recording"]["attempts"]
            rates[workers] = episodes / wall * 60
            print(f"{workers} worker(s): {episodes} demos ({attempts} attempts) in {wall:.0f} s = "
                  f"{rates[workers]:.1f} demos/min, {rates[workers] / workers:.1f} per worker")
        print(f"speed-up 1 -> 2 workers: {rates[2] / rates[1]:.2f}x; a {record.schema.DEMO_COUNTS[task]}-demo set at 2 "
              f"workers: ~{record.schema.DEMO_COUNTS[task] / rates[2]:.0f} min")
    finally:
        shutil.rmtree(tmp)


if __name__ == "__main__":
    typer.run(main)
