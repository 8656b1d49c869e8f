"""The names the whole toolkit shares, defined once.

Every stage imports from here: tasks, cameras, tactile streams, modalities, the
observation/action layout and the clocks. A second definition anywhere else is a bug.
"""
from __future__ import annotations

SCHEMA_VERSION = 1  # bump when the store layout changes incompatibly

# --- tasks -------------------------------------------------------------------------
TASKS = ("plug", "usb", "card", "book")
DEMO_COUNTS = {"plug": 96, "usb": 98, "card": 90, "book": 172}  # the paper's demo sets

# --- clocks (Hz) -------------------------------------------------------------------
CONTROL_HZ = 10  # policy and action rate; every stored array is indexed by this step
CAMERA_HZ = 30  # also the DIGITs' rate: the workcell renders every image stream, gels included, together
SKIN_HZ = 100
PHYSICS_HZ = 240  # PyBullet step; sim/ adds substeps on top

# --- cameras -----------------------------------------------------------------------
STATIC_CAMERAS = ("cam1", "cam2", "cam3")  # third-person
WRIST_CAMERA = "wrist"  # egocentric, on the gripper
CAMERAS = STATIC_CAMERAS + (WRIST_CAMERA,)
IMAGE_SIZE = 128
IMAGE_SHAPE = (IMAGE_SIZE, IMAGE_SIZE, 3)  # RGB uint8, HWC

# --- tactile -----------------------------------------------------------------------
SKIN = "skin"  # AnySkin on the LEFT finger
SKIN_CHIPS = ("centre", "left", "right", "up", "down")  # magnetometer data order
SKIN_AXES = ("x", "y", "z")
SKIN_DIM = len(SKIN_CHIPS) * len(SKIN_AXES)  # 15 values, microtesla
DIGITS = ("digit_left", "digit_right")  # one DIGIT per fingertip
DIGIT_NATIVE_SHAPE = (240, 320, 3)  # what the sensor streams (QVGA)
DIGIT_SHAPE = IMAGE_SHAPE  # what is stored and seen by policies
SENSORS = ("skin", "digit")  # tactile hardware choices at record time

# --- proprioception and action -------------------------------------------------------
# TCP position (m), orientation as the rotation vector (rad) of R_ref^T R from the fingers-down
# reference below (a quaternion would flip sign there: every fingers-down pose has w ~ 0), and
# the gripper (0 open .. 1 closed).
PROPRIO_FIELDS = ("x", "y", "z", "rx", "ry", "rz", "gripper")
PROPRIO_REFERENCE_QUAT = (1.0, 0.0, 0.0, 0.0)  # xyzw: TCP z pointing down, world-aligned
PROPRIO_DIM = len(PROPRIO_FIELDS)
ACTION_FIELDS = ("dx", "dy", "dz", "rx", "ry", "rz", "gripper")  # m, rotation vector (rad), 0 open..1 closed
ACTION_DIM = len(ACTION_FIELDS)
GRIPPER = ACTION_FIELDS.index("gripper")  # the action's absolute gripper command
CHUNK = 10  # actions predicted per policy call

# --- modalities for --modalities ------------------------------------------------------
MODALITIES = {
    "cam": STATIC_CAMERAS,
    "wrist": (WRIST_CAMERA,),
    "skin": (SKIN,),
    "digit": DIGITS,
    "proprio": ("proprio",),
}


def window(rate_hz: int) -> int:
    """Samples of a stream per control step (its window axis in the store)."""
    if rate_hz <= 0 or rate_hz % CONTROL_HZ:
        raise ValueError(f"rate {rate_hz} Hz is not a positive multiple of the {CONTROL_HZ} Hz control rate")
    return rate_hz // CONTROL_HZ


def parse_tasks(text: str) -> list[str]:
    """'plug, usb' -> ['plug', 'usb'] in the given order; ValueError names the first unknown one and what is allowed."""
    names = [n.strip() for n in text.split(",") if n.strip()]
    unknown = [n for n in names if n not in TASKS]
    if unknown or not names:
        raise ValueError(f"unknown task {(unknown or [text])[0]!r}; allowed: {', '.join(TASKS)}")
    return names


def parse_modalities(text: str | list[str] | tuple[str, ...]) -> tuple[str, ...]:
    """'cam,wrist,skin' -> ('cam', 'wrist', 'skin') in canonical order; ValueError names what is allowed."""
    names = [n.strip() for n in (text.split(",") if isinstance(text, str) else text) if n.strip()]
    unknown = [n for n in names if n not in MODALITIES]
    if unknown:
        raise ValueError(f"unknown modality {unknown[0]!r}; allowed: {', '.join(MODALITIES)}")
    if not names:
        raise ValueError(f"no modality given; allowed: {', '.join(MODALITIES)}")
    if not any(n in ("cam", "wrist") for n in names):
        raise ValueError("a policy needs a camera: include 'cam' or 'wrist'")
    return tuple(n for n in MODALITIES if n in names)


def modality_keys(modalities) -> tuple[str, ...]:
    """Store keys a set of modalities reads, e.g. ('cam', 'skin') -> ('cam1', 'cam2', 'cam3', 'skin')."""
    return tuple(k for m in parse_modalities(modalities) for k in MODALITIES[m])


def parse_sensors(text: str) -> tuple[str, ...]:
    names = [n.strip() for n in text.split(",") if n.strip()]
    bad = [n for n in names if n not in SENSORS]
    if bad or not names:
        raise ValueError(f"unknown sensor {(bad or [text])[0]!r}; allowed: skin, digit, skin,digit")
    return tuple(s for s in SENSORS if s in names)


def data_keys(sensors, camera_hz: int = CAMERA_HZ, skin_hz: int = SKIN_HZ):
    """Every array under data/ for a recording: key -> (per-step shape, dtype). DIGIT frames come at camera_hz."""
    keys = {"action": ((ACTION_DIM,), "float32"), "proprio": ((PROPRIO_DIM,), "float32")}
    for cam in CAMERAS:
        keys[cam] = ((window(camera_hz),) + IMAGE_SHAPE, "uint8")
    if "skin" in sensors:
        keys[SKIN] = ((window(skin_hz), SKIN_DIM), "float32")
    if "digit" in sensors:
        for d in DIGITS:
            keys[d] = ((window(camera_hz),) + DIGIT_SHAPE, "uint8")
    return keys
