"""The ViSk policy: a BAKU-style visuotactile transformer, and the helper that runs it at 10 Hz.

Read top to bottom: presets -> input preprocessing shared by training and deployment ->
encoders -> causal trunk -> the Policy (normalisation inside) -> checkpoints -> Runner.

One step of the policy sees one token per input: [cameras..., skin, digits..., proprio], for each
of the last `history` control steps (oldest first; BAKU's observation history; 1: the current step
only), then the learnable ACTION token. The trunk is causal, so only the action token (last) sees every input; its
output feeds an MLP head that predicts the next CHUNK actions, starting at the current step.
"""
from __future__ import annotations

import dataclasses
import math
import platform
import zlib
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

import schema


# --- presets: every size and training setting, written down once ---------------------------
@dataclasses.dataclass(frozen=True)
class Preset:
    channels: tuple[int, int, int]  # image encoder widths: stem, stage 1, stage 2 (ResNet-18: 64, 64, 128)
    blocks: int  # residual blocks per stage (ResNet-18: 2)
    groups: int  # GroupNorm groups
    keypoints: int  # spatial-softmax maps; each gives an (x, y) expectation
    token: int  # width of every input token
    width: int  # trunk width
    layers: int
    heads: int
    dropout: float
    head_hidden: int
    batch_size: int
    steps: int
    checkpoint_every: int
    eval_every: int
    shift: int = 4  # random-shift augmentation: crop of the image padded by this many pixels
    history: int = 1  # control steps of observations the policy sees (the current one and history - 1 before)
    lr: float = 1e-4
    weight_decay: float = 1e-4


PRESETS = {
    # The authors' sizes (REFERENCE.md section 2): about 8 M parameters, batch 256 for 10k steps.
    "paper": Preset(channels=(64, 64, 128), blocks=2, groups=8, keypoints=256, token=512, width=256,
                    layers=8, heads=4, dropout=0.1, head_hidden=256,
                    batch_size=256, steps=10_000, checkpoint_every=500, eval_every=500),
    # Same shape, sized by measurement (bench/bench_policy.py) to learn a task on a 2-core CPU in
    # minutes: the 128x128 input stays, the encoder is thin, the trunk shallow. No random shift: with
    # a few dozen demos from one start pose the policy reads the fixture's place in the static views,
    # and a 4-pixel shift (several mm at the plug strip) blurs it: on the quick plug set the ViSk
    # policy (seed 0) went from 0/10 held-out successes with shift 4 to 4/10 without (RESULTS.md).
    "quick": Preset(channels=(16, 16, 32), blocks=1, groups=4, keypoints=32, token=64, width=64,
                    layers=2, heads=2, dropout=0.1, head_hidden=128,
                    batch_size=16, steps=2000, checkpoint_every=500, eval_every=250, shift=0),
}
# With an observation history: a search that follows a path (a spiral, a sweep) depends on where along
# the path the hand is, which one observation does not show; three steps show the motion. With the
# spiral expert it did not help (plug, seed 0: 1 vs 1 of 10); with the straight slides it lifts both rows
# and they tie over five seeds (3.2 vs 3.2 of 10, RESULTS.md). It trains ~2.5x slower.
PRESETS["quick-h3"] = dataclasses.replace(PRESETS["quick"], history=3)


def describe_presets() -> str:
    lines = []
    for name, p in PRESETS.items():
        lines.append(f"{name}: encoder {p.channels} x{p.blocks} blocks, {p.keypoints} keypoints, token {p.token}; "
                     f"trunk {p.layers} layers x {p.heads} heads, width {p.width}; batch {p.batch_size}, "
                     f"{p.steps} steps, AdamW lr {p.lr:g} wd {p.weight_decay:g}, shift {p.shift} px, "
                     f"history {p.history}")
    return "\n".join(lines)


# --- input preprocessing, shared by the training sampler and the Runner ---------------------
SKIN_BASELINE_READINGS = 5  # median of the first readings of an episode (native rate) is its zero
SKIN_SCALE_FLOOR = 100.0  # uT: never divide a quiet channel's noise up to unit scale
DIGIT_MODES = ("raw", "first")  # DIGIT as recorded, or minus the episode's first frame


def skin_baseline(readings: np.ndarray) -> np.ndarray:
    """(n, 15) native-rate readings from the start of an episode -> (15,) zero point."""
    readings = np.asarray(readings, dtype=np.float32).reshape(-1, schema.SKIN_DIM)
    if len(readings) == 0:
        raise ValueError("skin baseline needs at least one reading")
    return np.median(readings[:SKIN_BASELINE_READINGS], axis=0).astype(np.float32)


def skin_scale(baselined: np.ndarray) -> np.ndarray:
    """(n, 15) baselined readings -> (15,) per-channel scale max(3 sigma, 100 uT).

    Each chip's x and y share one scale (the larger), so the in-plane direction of a shear
    survives normalisation; z has its own.
    """
    sigma = np.asarray(baselined, dtype=np.float64).reshape(-1, len(schema.SKIN_CHIPS), 3).std(axis=0)
    sigma[:, :2] = sigma[:, :2].max(axis=1, keepdims=True)
    return np.maximum(3.0 * sigma, SKIN_SCALE_FLOOR).reshape(-1).astype(np.float32)


def digit_input(frames: np.ndarray, first: np.ndarray | None) -> np.ndarray:
    """DIGIT frames as uint8 (raw) or as int16 difference to the episode's first frame."""
    return frames if first is None else frames.astype(np.int16) - first.astype(np.int16)


def images_to_tensor(images: torch.Tensor) -> torch.Tensor:
    """(..., H, W, 3) uint8 (or int16 differences) -> (..., 3, H, W) float in [0, 1] ([-1, 1]).

    Converted in the stored HWC layout and then viewed as CHW: a channels-last tensor, which is
    both the cheap conversion and the faster input for the CPU convolutions.
    """
    return images.float().div_(255.0).movedim(-1, -3)


# --- image encoder: ResNet-18 stem + two stages with GroupNorm, then spatial softmax --------
def _gn(channels: int, groups: int) -> nn.GroupNorm:
    return nn.GroupNorm(math.gcd(groups, channels), channels)


class BasicBlock(nn.Module):
    def __init__(self, cin: int, cout: int, stride: int, groups: int):
        super().__init__()
        self.conv1 = nn.Conv2d(cin, cout, 3, stride, 1, bias=False)
        self.gn1 = _gn(cout, groups)
        self.conv2 = nn.Conv2d(cout, cout, 3, 1, 1, bias=False)
        self.gn2 = _gn(cout, groups)
        self.shortcut = nn.Identity()
        if stride != 1 or cin != cout:
            self.shortcut = nn.Sequential(nn.Conv2d(cin, cout, 1, stride, bias=False), _gn(cout, groups))

    def forward(self, x):
        y = F.relu(self.gn1(self.conv1(x)))
        return F.relu(self.gn2(self.conv2(y)) + self.shortcut(x))


def spatial_softmax(features: torch.Tensor) -> torch.Tensor:
    """(N, K, H, W) maps -> (N, 2K) expected (x, y) of each map's softmax, in [-1, 1]."""
    n, k, h, w = features.shape
    prob = features.flatten(2).softmax(-1).view(n, k, h, w)
    xs = torch.linspace(-1, 1, w, device=features.device, dtype=features.dtype)
    ys = torch.linspace(-1, 1, h, device=features.device, dtype=features.dtype)
    x = (prob.sum(2) * xs).sum(-1)
    y = (prob.sum(3) * ys).sum(-1)
    return torch.cat([x, y], dim=1)


class ImageEncoder(nn.Module):
    """(N, 3, 128, 128) -> (N, token). Pixels in [0, 1]; no ImageNet normalisation."""

    def __init__(self, p: Preset):
        super().__init__()
        c0, c1, c2 = p.channels
        self.stem = nn.Sequential(nn.Conv2d(3, c0, 7, 2, 3, bias=False), _gn(c0, p.groups), nn.ReLU(),
                                  nn.MaxPool2d(3, 2, 1))
        self.stage1 = nn.Sequential(*[BasicBlock(c0 if i == 0 else c1, c1, 1, p.groups) for i in range(p.blocks)])
        self.stage2 = nn.Sequential(*[BasicBlock(c1 if i == 0 else c2, c2, 2 if i == 0 else 1, p.groups)
                                      for i in range(p.blocks)])
        self.keypoints = nn.Conv2d(c2, p.keypoints, 1)
        self.proj = nn.Linear(2 * p.keypoints, p.token)
        for m in self.modules():
            if isinstance(m, nn.Conv2d):
                nn.init.kaiming_normal_(m.weight, mode="fan_out", nonlinearity="relu")

    def forward(self, x):
        return self.proj(spatial_softmax(self.keypoints(self.stage2(self.stage1(self.stem(x))))))


def mlp_token(dim_in: int, token: int) -> nn.Sequential:
    return nn.Sequential(nn.Linear(dim_in, token), nn.ReLU(), nn.Linear(token, token))


# --- trunk: GPT-style causal decoder, pre-LayerNorm ----------------------------------------
class Block(nn.Module):
    def __init__(self, width: int, heads: int, dropout: float):
        super().__init__()
        self.heads, self.dropout = heads, dropout
        self.ln1 = nn.LayerNorm(width)
        self.qkv = nn.Linear(width, 3 * width)
        self.attn_proj = nn.Linear(width, width)
        self.ln2 = nn.LayerNorm(width)
        self.fc = nn.Linear(width, 4 * width)
        self.mlp_proj = nn.Linear(4 * width, width)
        self.drop = nn.Dropout(dropout)

    def forward(self, x):
        b, t, c = x.shape
        q, k, v = self.qkv(self.ln1(x)).split(c, dim=2)
        q, k, v = (z.view(b, t, self.heads, c // self.heads).transpose(1, 2) for z in (q, k, v))
        y = F.scaled_dot_product_attention(q, k, v, is_causal=True, dropout_p=self.dropout if self.training else 0.0)
        x = x + self.drop(self.attn_proj(y.transpose(1, 2).reshape(b, t, c)))
        return x + self.drop(self.mlp_proj(F.gelu(self.fc(self.ln2(x)))))


class Trunk(nn.Module):
    def __init__(self, p: Preset, n_tokens: int):
        super().__init__()
        self.inp = nn.Linear(p.token, p.width)
        self.pos = nn.Parameter(torch.zeros(1, n_tokens, p.width))
        self.drop = nn.Dropout(p.dropout)
        self.blocks = nn.ModuleList(Block(p.width, p.heads, p.dropout) for _ in range(p.layers))
        self.ln_f = nn.LayerNorm(p.width)
        # nanoGPT init, applied to the trunk only so nothing later overwrites it (a defect of the originals)
        for m in self.modules():
            if isinstance(m, nn.Linear):
                nn.init.normal_(m.weight, std=0.02)
                nn.init.zeros_(m.bias)
        for b in self.blocks:
            for proj in (b.attn_proj, b.mlp_proj):
                nn.init.normal_(proj.weight, std=0.02 / math.sqrt(2 * p.layers))
        # Last, as its size depends on the inputs: rows with other inputs keep the same block weights.
        nn.init.normal_(self.pos, std=0.02)

    def forward(self, tokens):  # (B, T, token) -> (B, T, width)
        x = self.drop(self.inp(tokens) + self.pos)
        for b in self.blocks:
            x = b(x)
        return self.ln_f(x)


# --- the policy -------------------------------------------------------------------------
def make_config(preset: str, modalities, digit_mode: str = "raw") -> dict:
    """The JSON-able description a checkpoint carries; Policy(config) rebuilds the network."""
    if preset not in PRESETS:
        raise ValueError(f"unknown preset {preset!r}; allowed: {', '.join(PRESETS)}")
    if digit_mode not in DIGIT_MODES:
        raise ValueError(f"unknown DIGIT mode {digit_mode!r}; allowed: {', '.join(DIGIT_MODES)}")
    modalities = schema.parse_modalities(modalities)
    sizes = dataclasses.asdict(PRESETS[preset])
    sizes["channels"] = list(sizes["channels"])  # JSON has no tuples; keep config == its JSON round trip
    return {"preset": preset, **sizes, "modalities": list(modalities),
            "keys": list(schema.modality_keys(modalities)), "digit_mode": digit_mode, "chunk": schema.CHUNK}


def complete_config(config: dict) -> dict:
    """A checkpoint's config with the preset fields it predates (added since it was written) at their defaults."""
    defaults = {f.name: f.default for f in dataclasses.fields(Preset) if f.default is not dataclasses.MISSING}
    return {**defaults, **config}


class Policy(nn.Module):
    """obs dict (schema keys) -> (B, CHUNK, ACTION_DIM) actions.

    Inputs as the sampler and the Runner give them: images float (B, 3, H, W) (see
    images_to_tensor), skin baselined in uT (B, 15), proprio raw (B, 7); with a history of
    H > 1 steps every input has a time axis after the batch, (B, H, ...), oldest first. Skin
    scale, proprio mean/std and the action range are buffers, so they travel in the state dict.
    """

    def __init__(self, config: dict):
        super().__init__()
        self.config = config = complete_config(config)
        p = Preset(**{f.name: config[f.name] for f in dataclasses.fields(Preset)})
        keys = config["keys"]
        self.cameras = [k for k in keys if k in schema.CAMERAS]
        self.digits = [k for k in keys if k in schema.DIGITS]
        self.use_skin, self.use_proprio = schema.SKIN in keys, "proprio" in keys
        self.chunk, self.history = config["chunk"], p.history
        # Each part draws its initial weights from a stream of its own, so two rows built under one
        # seed (vision-only and ViSk, say) start their common parts from the same weights: a matched pair.
        base = int(torch.randint(0, 2**62, ()))

        def own(name, make):
            with torch.random.fork_rng(devices=[]):
                torch.manual_seed(base + zlib.crc32(name.encode()))
                return make()

        self.camera_encoder = own("camera_encoder", lambda: ImageEncoder(p))
        self.digit_encoder = own("digit_encoder", lambda: ImageEncoder(p)) if self.digits else None
        self.skin_encoder = own("skin_encoder", lambda: mlp_token(schema.SKIN_DIM, p.token)) if self.use_skin else None
        self.proprio_encoder = (own("proprio_encoder", lambda: mlp_token(schema.PROPRIO_DIM, p.token))
                                if self.use_proprio else None)
        self.action_token = own("action_token", lambda: nn.Parameter(torch.randn(1, 1, p.token) * 0.02))
        self.tokens_per_step = len(self.cameras) + self.use_skin + len(self.digits) + self.use_proprio
        self.trunk = own("trunk", lambda: Trunk(p, self.history * self.tokens_per_step + 1))
        self.head = own("head", lambda: nn.Sequential(nn.Linear(p.width, p.head_hidden), nn.ReLU(),
                                                      nn.Linear(p.head_hidden, p.head_hidden), nn.ReLU(),
                                                      nn.Linear(p.head_hidden, schema.ACTION_DIM * self.chunk),
                                                      nn.Tanh()))
        self.register_buffer("action_centre", torch.zeros(schema.ACTION_DIM))
        self.register_buffer("action_half_range", torch.ones(schema.ACTION_DIM))
        self.register_buffer("proprio_mean", torch.zeros(schema.PROPRIO_DIM))
        self.register_buffer("proprio_std", torch.ones(schema.PROPRIO_DIM))
        self.register_buffer("skin_scale", torch.full((schema.SKIN_DIM,), SKIN_SCALE_FLOOR))

    def set_stats(self, stats: dict) -> None:
        """Copy normalisation statistics (numpy or torch) into the buffers."""
        for name, value in stats.items():
            getattr(self, name).copy_(torch.as_tensor(np.asarray(value), dtype=torch.float32))

    def normalise_actions(self, actions):  # data range -> [-1, 1], the Tanh head's range
        return (actions - self.action_centre) / self.action_half_range

    def forward(self, obs: dict) -> torch.Tensor:
        """Normalised action chunk (B, CHUNK, ACTION_DIM) in [-1, 1]."""
        b = obs[self.cameras[0]].shape[0]
        if self.history > 1:  # every step of every sample through the encoders at once
            obs = {k: v.flatten(0, 1) for k, v in obs.items() if k in self.config["keys"]}
        n = b * self.history
        cams = torch.cat([obs[k] for k in self.cameras])  # one batched pass through the shared encoder
        tokens = [self.camera_encoder(cams).view(len(self.cameras), n, -1).transpose(0, 1)]
        if self.use_skin:
            tokens.append(self.skin_encoder(obs[schema.SKIN] / self.skin_scale)[:, None])
        if self.digits:
            digits = torch.cat([obs[k] for k in self.digits])
            tokens.append(self.digit_encoder(digits).view(len(self.digits), n, -1).transpose(0, 1))
        if self.use_proprio:
            tokens.append(self.proprio_encoder((obs["proprio"] - self.proprio_mean) / self.proprio_std)[:, None])
        steps = torch.cat(tokens, dim=1).view(b, self.history * self.tokens_per_step, -1)  # oldest step first
        features = self.trunk(torch.cat([steps, self.action_token.expand(b, -1, -1)], dim=1))[:, -1]
        return self.head(features).view(b, self.chunk, schema.ACTION_DIM)

    def loss(self, predicted: torch.Tensor, actions: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        """MSE in normalised action space over the chunk slots that lie inside the episode.

        Takes the forward output rather than obs, so a DDP wrapper can run the forward pass.
        """
        err = (predicted - self.normalise_actions(actions)).pow(2).mean(-1)
        return (err * mask).sum() / mask.sum().clamp(min=1)

    @torch.no_grad()
    def predict(self, obs: dict) -> torch.Tensor:
        """Action chunk in the data's units (B, CHUNK, ACTION_DIM)."""
        return self(obs) * self.action_half_range + self.action_centre


def load_policy(path, device="cpu") -> Policy:
    """A trained Policy from a checkpoint alone (config and statistics travel inside it)."""
    ckpt = torch.load(path, map_location=device, weights_only=True)
    policy = Policy(ckpt["config"])
    policy.load_state_dict(ckpt["model"])
    return policy.to(device).eval()


def machine() -> dict:
    """Where a run ran, beside its code and seed: one quick policy scored 7/10 on one CPU and 3/10 on
    another with the same code and seeds (RESULTS.md), so every run and evaluation records this."""
    from importlib.metadata import PackageNotFoundError, version

    def installed(lib):
        try:
            return version(lib)
        except PackageNotFoundError:
            return None

    cpuinfo = Path("/proc/cpuinfo")
    names = [line.split(":", 1)[1].strip() for line in (cpuinfo.read_text().splitlines() if cpuinfo.exists() else [])
             if line.startswith("model name")]
    return {"cpu": names[0] if names else platform.processor(),
            "torch_cpu_kernels": torch.backends.cpu.get_cpu_capability(), "python": platform.python_version(),
            **{lib: installed(lib) for lib in ("torch", "numpy", "pybullet", "zarr", "opencv-python-headless")}}


# --- deployment: 10 Hz loop with ACT-style temporal ensembling ------------------------------
ENSEMBLE_K = 0.01  # the paper's temporal smoothing (ACT): every chunk's word on now counts nearly equally


class TemporalEnsemble:
    """Blend every chunk's prediction for the current step, weights exp(-k i), i = 0 the OLDEST.

    history[s] is the chunk predicted s steps ago, so history[s, s] is its word on now. `filled`
    marks real predictions explicitly; a genuinely zero action is still a prediction.
    """

    def __init__(self, chunk: int = schema.CHUNK, action_dim: int = schema.ACTION_DIM, k: float = ENSEMBLE_K):
        self.k = k
        self.history = np.zeros((chunk, chunk, action_dim))
        self.filled = np.zeros(chunk, dtype=bool)

    def reset(self):
        self.history[:] = 0.0
        self.filled[:] = False

    def __call__(self, chunk_actions: np.ndarray) -> np.ndarray:
        self.history = np.roll(self.history, 1, axis=0)
        self.filled = np.roll(self.filled, 1)
        self.history[0], self.filled[0] = chunk_actions, True
        ages = np.arange(len(self.filled))
        candidates = self.history[ages, ages][self.filled][::-1]  # oldest first
        weights = np.exp(-self.k * np.arange(len(candidates)))
        return (weights / weights.sum()) @ candidates


class Runner:
    """Runs a Policy one 10 Hz step at a time: runner.reset(first_skin_readings); runner.act(obs).

    obs holds the latest frames (128, 128, 3) uint8 per camera/DIGIT key, skin (15,) raw uT,
    proprio (7,). The skin baseline is the median of the 5 readings given to reset(); given
    None, the first skin reading act() sees becomes the baseline.
    """

    def __init__(self, policy: Policy | str | Path, k: float = ENSEMBLE_K, device: str = "cpu"):
        self.policy = policy.to(device).eval() if isinstance(policy, Policy) else load_policy(policy, device)
        self.device = device
        self.keys = self.policy.config["keys"]
        self.digit_first = self.policy.config["digit_mode"] == "first"
        self.ensemble = TemporalEnsemble(self.policy.chunk, schema.ACTION_DIM, k)
        self.reset()

    def reset(self, first_skin_readings: np.ndarray | None = None) -> None:
        self.ensemble.reset()
        self.past = []  # the policy's inputs at the last history - 1 steps, oldest first
        self.baseline = None if first_skin_readings is None else skin_baseline(first_skin_readings)
        self.first_digit = {}

    def _inputs(self, obs: dict) -> dict:
        missing = [k for k in self.keys if k not in obs]
        if missing:
            raise ValueError(f"observation lacks {', '.join(missing)}; the policy reads {', '.join(self.keys)}")
        inputs = {}
        for key in self.keys:
            value = np.asarray(obs[key])
            if key == schema.SKIN:
                if self.baseline is None:
                    self.baseline = skin_baseline(value[None])
                value = (value - self.baseline).astype(np.float32)
            elif key in schema.DIGITS and self.digit_first:
                value = digit_input(value, self.first_digit.setdefault(key, value.copy()))
            elif key == "proprio":
                value = value.astype(np.float32)
            tensor = torch.from_numpy(np.ascontiguousarray(value))[None].to(self.device)
            inputs[key] = images_to_tensor(tensor) if key in schema.CAMERAS or key in schema.DIGITS else tensor
        return inputs

    def _with_history(self, inputs: dict) -> dict:
        """Stack the last `history` steps' inputs on a time axis; before there are enough, the first step
        stands in for the missing ones, as the training sampler does at an episode's start."""
        h = self.policy.history
        if h == 1:
            return inputs
        steps = (self.past + [inputs])[-h:]
        self.past = steps[1:] if len(steps) == h else steps
        steps = [steps[0]] * (h - len(steps)) + steps
        return {k: torch.stack([s[k] for s in steps], dim=1) for k in inputs}

    @torch.inference_mode()
    def chunk(self, obs: dict) -> np.ndarray:
        """This step's predicted action chunk (CHUNK, ACTION_DIM), before the ensemble blends it in."""
        return self.policy.predict(self._with_history(self._inputs(obs)))[0].double().cpu().numpy()

    def act(self, obs: dict) -> np.ndarray:
        return self.ensemble(self.chunk(obs)).astype(np.float32)
