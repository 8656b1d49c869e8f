"""Policy cost per preset: parameters, training samples/s, data-loading share, inference latency.

    python bench/bench_policy.py [--steps 5] [--paper-batch 64] [--device cpu|cuda]

Inputs are the issue's deployment case: four cameras (cam, wrist) and the skin. Training steps
are the real ones (sampler gather, to_device with augmentation, forward, backward, AdamW) on
synthetic demos held in RAM, as train.py holds a loaded store. Threads: whatever torch uses
(set OMP_NUM_THREADS / torch.set_num_threads yourself); printed on the first line.
Targets (issue 7): data loading below 10 % of a step; a 10 Hz step within 30 ms (paper) and
5 ms (quick) on 2 CPU cores.
"""
import os
import sys
import time
from pathlib import Path

import numpy as np
import torch
import typer

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
import schema  # noqa: E402
import train  # noqa: E402
import visk  # noqa: E402
from data import sampler as sampling  # noqa: E402

MODALITIES = "cam,wrist,skin"


def synthetic_demos(steps: int, episode_length: int = 50, seed: int = 0) -> sampling.Demos:
    rng = np.random.default_rng(seed)
    keys = schema.modality_keys(MODALITIES)
    return sampling.Demos(
        keys=keys, digit_mode="raw",
        frames={k: rng.integers(0, 256, (steps, *schema.IMAGE_SHAPE), dtype=np.uint8) for k in schema.CAMERAS},
        first_frames={}, skin=rng.normal(0, 50, (steps, schema.SKIN_DIM)).astype(np.float32),
        skin_readings=rng.normal(0, 50, (steps, schema.SKIN_DIM)).astype(np.float32),
        proprio=rng.normal(size=(steps, schema.PROPRIO_DIM)).astype(np.float32),
        actions=rng.normal(size=(steps, schema.ACTION_DIM)).astype(np.float32),
        episode=np.arange(steps) // episode_length,
        end=(np.arange(steps) // episode_length + 1) * episode_length)


def sync(device):
    if device.type == "cuda":
        torch.cuda.synchronize()


def bench_training(policy, demos, batch, steps, device) -> dict:
    """Median seconds per training step and per phase: sampling (index gather into RAM arrays),
    preparation (to the device, uint8 -> float, augmentation) and the model (forward, backward,
    AdamW). Medians, because other work on a shared machine only ever adds time."""
    sampler = sampling.Sampler(demos, seed=0)
    optimiser = torch.optim.AdamW(policy.parameters(), lr=1e-4, weight_decay=1e-4)
    policy.train()
    phases = []
    for i in range(steps + 2):  # two warm-up steps
        t0 = time.perf_counter()
        batch_ = sampler.sample(batch)
        t1 = time.perf_counter()
        obs = train.to_device(batch_, device, shift=policy.config["shift"])
        sync(device)
        t2 = time.perf_counter()
        loss = policy.loss(policy(obs), obs["action"], obs["mask"])
        optimiser.zero_grad(set_to_none=True)
        loss.backward()
        optimiser.step()
        sync(device)
        if i >= 2:
            phases.append((t1 - t0, t2 - t1, time.perf_counter() - t2))
    sample, prepare, model = np.median(np.array(phases), axis=0)
    return {"step": sample + prepare + model, "sample": sample, "prepare": prepare, "model": model}


def bench_inference(policy, repeats: int = 50) -> float:
    """Milliseconds per Runner.act (preprocessing, forward, ensembling) at batch 1, on CPU."""
    runner = visk.Runner(policy.cpu())
    rng = np.random.default_rng(0)
    runner.reset(rng.normal(3000, 10, (5, schema.SKIN_DIM)))
    obs = {k: rng.integers(0, 256, schema.IMAGE_SHAPE, dtype=np.uint8) for k in schema.CAMERAS}
    obs.update(skin=rng.normal(3000, 10, schema.SKIN_DIM).astype(np.float32),
               proprio=np.zeros(schema.PROPRIO_DIM, np.float32))
    for _ in range(5):
        runner.act(obs)
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        runner.act(obs)
        times.append(time.perf_counter() - t0)
    return 1000 * float(np.median(times))


def main(steps: int = typer.Option(5, help="timed training steps per preset"),
         paper_batch: int = typer.Option(64, help="paper preset batch for the timing (its own is 256: ~25 s a step on CPU)"),
         device: str = typer.Option("cpu", help="training device for the timing; inference is always CPU")):
    dev = torch.device(device)
    print(f"torch {torch.__version__}, {torch.get_num_threads()} threads, training on {dev}; inputs: {MODALITIES}; "
          f"load average {os.getloadavg()[0]:.2f} (other work on the machine slows every number)")
    demos = synthetic_demos(2000)
    for name, preset in visk.PRESETS.items():
        torch.manual_seed(0)
        policy = visk.Policy(visk.make_config(name, MODALITIES)).to(dev)
        count = lambda m: sum(p.numel() for p in m.parameters()) / 1e6
        batch = paper_batch if name == "paper" else preset.batch_size
        t = bench_training(policy, demos, batch, steps, dev)
        latency = bench_inference(policy)
        print(f"{name:5s}: {count(policy):.3f} M parameters (image encoder {count(policy.camera_encoder):.3f}, "
              f"skin {count(policy.skin_encoder):.3f}, trunk {count(policy.trunk):.3f}, head {count(policy.head):.3f})")
        print(f"       training {batch / t['step']:.1f} samples/s at batch {batch} ({1000 * t['step']:.0f} ms/step): "
              f"data loading {100 * t['sample'] / t['step']:.1f} %, augmentation and transfer "
              f"{100 * t['prepare'] / t['step']:.1f} %, model {100 * t['model'] / t['step']:.1f} %")
        print(f"       inference {latency:.1f} ms per 10 Hz step (Runner.act, batch 1, CPU)")


if __name__ == "__main__":
    typer.run(main)
