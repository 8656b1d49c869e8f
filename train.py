"""Train the ViSk policy on recorded demonstrations.

python train.py --data demos/plug.zarr --modalities cam,wrist,skin [--preset quick|paper]

torchrun --nproc-per-node 2 train.py --data ... --modalities ...  (DDP: gloo on CPU, nccl on GPU)

A run folder holds config.json, metrics.csv (train / validation loss, samples/s, data-loading
share) and checkpoints/<step>.pt plus checkpoints/last.pt, all written atomically. --resume
continues from last.pt with the model, optimiser, every RNG and the step restored.
"""
from __future__ import annotations

import csv
import json
import os
import random
import time
from pathlib import Path

import numpy as np
import torch
import torch.distributed as dist
import typer
from tqdm import tqdm

import schema
import visk
from data import sampler as sampling
from data.store import StoreError

VAL_SAMPLES = 512  # validation steps per evaluation, evenly spaced over the validation episodes
# data_share: time spent producing the batch (sampling, transfer, augmentation) over the step time
METRICS = ("step", "train_loss", "val_loss", "samples_per_s", "data_share", "elapsed_s")

app = typer.Typer(add_completion=False, pretty_exceptions_enable=False, rich_markup_mode=None)


# --- augmentation: on the batch, in torch, on the training device ----------------------------
def augment(images: torch.Tensor, pad: int = 4) -> torch.Tensor:
    """(B, [T,] H, W, 3) uint8 -> (B, [T,] 3, H, W) float in [0, 1], shifted and colour-jittered per sample.

    Shift: a random crop of the image padded by `pad` edge pixels, done as clamped indices.
    Jitter: brightness 0.3, contrast 0.3, saturation 0.2 are each linear in the pixel, so they
    compose into one 3x3 colour map plus an offset per image: one pass over the pixels (this
    machine is memory-bound), clamped once at the end rather than after every stage.
    The T frames of an observation history share their sample's draw, so the motion between them survives.
    """
    frames = images if images.dim() == 5 else images[:, None]
    b, t, h, w, _ = frames.shape
    dev = images.device
    dy, dx = torch.randint(-pad, pad + 1, (2, b, 1), device=dev)
    rows = (torch.arange(h, device=dev) + dy).clamp_(0, h - 1)
    cols = (torch.arange(w, device=dev) + dx).clamp_(0, w - 1)
    x = torch.gather(frames.reshape(b, t, h, w * 3), 2, rows[:, None, :, None].expand(b, t, h, w * 3))
    x = torch.gather(x.view(b, t, h, w, 3), 3, cols[:, None, None, :, None].expand(b, t, h, w, 3))

    def factor(spread):
        return 1 + (torch.rand(b, 1, 1, device=dev) * 2 - 1) * spread

    luma = torch.tensor([0.299, 0.587, 0.114], device=dev)
    brightness, contrast, saturation = factor(0.3), factor(0.3), factor(0.2)
    # saturation s: x -> s x + (1 - s) gray(x); contrast c about the mean gray m of the brightened image
    sat = saturation * torch.eye(3, device=dev) + (1 - saturation) * luma  # rows: output channels
    colour = contrast * brightness * sat / 255.0
    mean_gray = (x.sum((2, 3), dtype=torch.float32) / (h * w)) @ luma / 255.0  # (B, T)
    offset = (1 - contrast[:, 0]) * brightness[:, 0] * mean_gray
    y = torch.matmul(x.float().view(b, t, h * w, 3), colour.transpose(1, 2)[:, None]) + offset[:, :, None, None]
    y = y.clamp_(0, 1).view(b, t, h, w, 3).movedim(-1, -3)
    return y if images.dim() == 5 else y[:, 0]


def to_device(batch: dict, device, shift: int | None = None) -> dict:
    """Sampler batch -> Policy inputs (and targets) on the device; cameras augmented (random shift by
    `shift` pixels, colour jitter) when a shift is given, i.e. when training."""
    obs = {}
    for key, value in batch.items():
        value = value.to(device, non_blocking=True)
        if shift is not None and key in schema.CAMERAS:  # DIGIT images are not photographs of a scene
            value = augment(value, shift)
        elif key in schema.CAMERAS + schema.DIGITS:
            value = visk.images_to_tensor(value)
        obs[key] = value
    return obs


# --- run folder: atomic writes ---------------------------------------------------------------
def write_atomic(path: Path, write) -> None:
    tmp = path.with_name(path.name + ".tmp")
    write(tmp)
    os.replace(tmp, path)


def write_json(path: Path, obj) -> None:
    write_atomic(path, lambda p: p.write_text(json.dumps(obj, indent=2) + "\n"))


def write_metrics(path: Path, rows: list[dict]) -> None:
    def write(p):
        with open(p, "w", newline="") as f:
            w = csv.DictWriter(f, METRICS)
            w.writeheader()
            w.writerows(rows)
    write_atomic(path, write)


def read_metrics(path: Path, upto: int) -> list[dict]:
    """Rows logged up to a resumed step; later ones belong to the steps about to be redone."""
    if not path.exists():
        return []
    with open(path, newline="") as f:
        return [row for row in csv.DictReader(f) if int(row["step"]) <= upto]


def rng_state(sampler: sampling.Sampler) -> dict:
    _, keys, pos, has_gauss, gauss = np.random.get_state()
    state = {"torch": torch.get_rng_state(), "numpy": [keys.tolist(), pos, has_gauss, gauss],
             "python": random.getstate(), "sampler": sampler.state_dict()}
    if torch.cuda.is_available():
        state["cuda"] = torch.cuda.get_rng_state_all()
    return state


def set_rng_state(state: dict, sampler: sampling.Sampler) -> None:
    torch.set_rng_state(state["torch"])
    keys, pos, has_gauss, gauss = state["numpy"]
    np.random.set_state(("MT19937", np.array(keys, dtype=np.uint32), pos, has_gauss, gauss))
    random.setstate(state["python"])
    sampler.load_state_dict(state["sampler"])
    if "cuda" in state and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(state["cuda"])


# --- distributed -------------------------------------------------------------------------------
def setup_distributed(device: str) -> tuple[int, int, torch.device]:
    """Rank, world size and this process's device; torchrun's environment turns DDP on."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    rank, local = int(os.environ.get("RANK", "0")), int(os.environ.get("LOCAL_RANK", "0"))
    if device == "auto":
        device = "cuda" if torch.cuda.is_available() else "cpu"
    if device == "cuda" and not torch.cuda.is_available():
        raise typer.BadParameter("CUDA is not available on this machine; use --device cpu", param_hint="--device")
    dev = torch.device(f"cuda:{local}" if device == "cuda" else "cpu")
    if dev.type == "cuda":
        torch.cuda.set_device(dev)
    if world > 1:
        dist.init_process_group("nccl" if dev.type == "cuda" else "gloo")
    return rank, world, dev


def gather(obj, world: int) -> list:
    if world == 1:
        return [obj]
    out = [None] * world
    dist.all_gather_object(out, obj)
    return out


@app.command(help=__doc__ + "\n\nPresets:\n\n" + visk.describe_presets().replace("\n", "\n\n"))
def main(
    data: list[Path] = typer.Option(..., "--data", help="episode store(s); repeat to train on several"),
    modalities: str = typer.Option(..., help=f"comma list of {', '.join(schema.MODALITIES)}"),
    preset: str = typer.Option("quick", help=f"one of {', '.join(visk.PRESETS)}"),
    steps: int = typer.Option(None, help="training steps [default: the preset's]"),
    batch_size: int = typer.Option(None, help="global batch, split over DDP ranks [default: the preset's]"),
    seed: int = typer.Option(0),
    out: Path = typer.Option(None, help="run folder [default: runs/<task>_<modalities>_<preset>_s<seed>]"),
    device: str = typer.Option("auto", help="auto, cpu or cuda"),
    resume: bool = typer.Option(False, help="continue from <out>/checkpoints/last.pt if present"),
    digit_mode: str = typer.Option("raw", help="DIGIT images raw, or minus the episode's first frame: raw|first"),
    val_fraction: float = typer.Option(0.1, help="episodes per store held out for validation"),
    checkpoint_every: int = typer.Option(None, help="[default: the preset's]"),
    eval_every: int = typer.Option(None, help="validation and a metrics row every N steps [default: the preset's]"),
    freeze_skin: bool = typer.Option(False, help="a diagnostic: train a skin policy on each episode's first skin "
                                     "reading at every step, so that its token never feels a contact (kept out of "
                                     "the tables)"),
):
    try:
        config = visk.make_config(preset, modalities, digit_mode)
    except ValueError as e:
        hint = "--preset" if "preset" in str(e) else "--digit-mode" if "DIGIT" in str(e) else "--modalities"
        raise typer.BadParameter(str(e), param_hint=hint) from None
    if freeze_skin and "skin" not in config["modalities"]:
        raise typer.BadParameter("--freeze-skin needs a policy that reads the skin", param_hint="--freeze-skin")
    p = visk.PRESETS[preset]
    steps, batch_size = steps or p.steps, batch_size or p.batch_size
    checkpoint_every, eval_every = checkpoint_every or p.checkpoint_every, eval_every or p.eval_every
    if device not in ("auto", "cpu", "cuda"):
        raise typer.BadParameter(f"unknown device {device!r}; allowed: auto, cpu, cuda", param_hint="--device")
    try:
        stores = sampling.open_stores(data, config["modalities"])
    except StoreError as e:
        raise typer.BadParameter(str(e), param_hint="--data") from None
    except ValueError as e:  # an empty store, or one without a modality's keys
        raise typer.BadParameter(str(e), param_hint="--data" if "no episodes" in str(e) else "--modalities") from None

    rank, world, dev = setup_distributed(device)
    if batch_size % world:
        raise typer.BadParameter(f"batch {batch_size} does not split over {world} ranks", param_hint="--batch-size")
    main_rank = rank == 0
    task = stores[0].attrs["task"]
    if any(s.attrs["task"] != task for s in stores):
        raise typer.BadParameter(f"the stores hold different tasks ({', '.join(s.attrs['task'] for s in stores)}); "
                                 "train one task per run", param_hint="--data")
    out = out or Path("runs") / f"{task}_{'-'.join(config['modalities'])}_{preset}_s{seed}"
    ckpt_dir = out / "checkpoints"
    last = ckpt_dir / "last.pt"
    if last.exists() and not resume:
        raise typer.BadParameter(f"{out} already holds a run; pass --resume or choose another --out", param_hint="--out")

    # Data: an episode-level split per store; statistics from the training episodes only.
    splits = [s.split(val_fraction, seed) for s in stores]
    train_demos = sampling.load(stores, [t for t, _ in splits], config["modalities"], digit_mode)
    val_demos = (sampling.load(stores, [v for _, v in splits], config["modalities"], digit_mode)
                 if main_rank and any(len(v) for _, v in splits) else None)  # rank 0 validates
    stats = sampling.statistics(train_demos)
    if freeze_skin:
        train_demos = sampling.frozen_skin(train_demos)
        val_demos = None if val_demos is None else sampling.frozen_skin(val_demos)

    # Same initial weights on every rank; from here each rank draws its own randomness.
    torch.manual_seed(seed)
    policy = visk.Policy(config)
    policy.set_stats(stats)
    policy.to(dev)
    torch.manual_seed(seed * 1000 + rank)
    np.random.seed(seed * 1000 + rank)
    random.seed(seed * 1000 + rank)
    sampler = sampling.Sampler(train_demos, seed=np.random.SeedSequence([seed, rank]), history=p.history)
    # The statistics buffers never change, so DDP need not broadcast them every step.
    model = torch.nn.parallel.DistributedDataParallel(policy, broadcast_buffers=False) if world > 1 else policy
    optimiser = torch.optim.AdamW(policy.parameters(), lr=p.lr, weight_decay=p.weight_decay)

    start, rows = 0, []
    if resume and last.exists():
        ckpt = torch.load(last, map_location="cpu", weights_only=True)  # RNG states must stay on the CPU
        if visk.complete_config(ckpt["config"]) != config:
            raise typer.BadParameter(f"{last} was trained with another model config; choose another --out",
                                     param_hint="--resume")
        if len(ckpt["rng"]) != world:
            raise typer.BadParameter(f"{last} was written by {len(ckpt['rng'])} ranks, not {world}", param_hint="--resume")
        policy.load_state_dict(ckpt["model"])
        optimiser.load_state_dict(ckpt["optimizer"])
        set_rng_state(ckpt["rng"][rank], sampler)
        start = ckpt["step"]
        rows = read_metrics(out / "metrics.csv", start)
    run = {"data": [str(d) for d in data], "task": task, "sensors": stores[0].attrs["sensors"], "steps": steps, "batch_size": batch_size, "seed": seed,
           "device": str(dev), "world_size": world, "val_fraction": val_fraction, "checkpoint_every": checkpoint_every,
           "eval_every": eval_every, "train_episodes": [t.tolist() for t, _ in splits],
           "val_episodes": [v.tolist() for _, v in splits], "freeze_skin": freeze_skin, "machine": {**visk.machine(), "threads": torch.get_num_threads()}}
    if main_rank:
        ckpt_dir.mkdir(parents=True, exist_ok=True)
        write_json(out / "config.json", {"model": config, "run": run,
                                         "stats": {k: np.asarray(v).tolist() for k, v in stats.items()}})

    def validate() -> float | None:
        if val_demos is None:
            return None
        policy.eval()
        total = count = 0.0
        with torch.no_grad():
            for batch in sampling.Sampler(val_demos, seed=0, history=p.history).sweep(max(batch_size // world, 1), VAL_SAMPLES):
                obs = to_device(batch, dev)
                loss = policy.loss(policy(obs), obs["action"], obs["mask"])
                total, count = total + loss.item() * len(obs["mask"]), count + len(obs["mask"])
        policy.train()
        return total / count

    def save(step: int) -> None:
        states = gather(rng_state(sampler), world)  # every rank takes part; rank 0 writes
        if main_rank:
            ckpt = {"config": config, "model": policy.state_dict(), "optimizer": optimiser.state_dict(),
                    "step": step, "rng": states, "run": run}
            for path in (ckpt_dir / f"{step}.pt", last):
                write_atomic(path, lambda t: torch.save(ckpt, t))

    policy.train()
    bar = tqdm(range(start + 1, steps + 1), initial=start, total=steps, disable=not main_rank, desc=out.name)
    losses, t_data, t_log, began = [], 0.0, time.perf_counter(), time.perf_counter()
    for step in bar:
        t0 = time.perf_counter()
        batch = sampler.sample(batch_size // world)
        obs = to_device(batch, dev, shift=p.shift)
        t_data += time.perf_counter() - t0
        loss = policy.loss(model(obs), obs["action"], obs["mask"])
        optimiser.zero_grad(set_to_none=True)
        loss.backward()
        optimiser.step()
        losses.append(loss.item())
        if step % eval_every == 0 or step == steps:
            elapsed = time.perf_counter() - t_log
            val = validate() if main_rank else None
            rows.append({"step": step, "train_loss": f"{np.mean(losses):.6f}",
                         "val_loss": "" if val is None else f"{val:.6f}",
                         "samples_per_s": f"{len(losses) * batch_size / elapsed:.2f}",
                         "data_share": f"{t_data / elapsed:.4f}", "elapsed_s": f"{time.perf_counter() - began:.1f}"})
            if main_rank:
                write_metrics(out / "metrics.csv", rows)
                bar.set_postfix(loss=f"{np.mean(losses):.4f}", val="-" if val is None else f"{val:.4f}")
            losses, t_data, t_log = [], 0.0, time.perf_counter()
        if step % checkpoint_every == 0 or step == steps:
            save(step)
    bar.close()
    if world > 1:
        dist.destroy_process_group()
    if main_rank:
        print(f"done: {out} (last checkpoint {last})")


if __name__ == "__main__":
    app()
