"""Time the tactile sensor models: one AnySkin reading (target <= 0.2 ms, under 5 % of the 10 ms
between readings) and one DIGIT frame (target <= 10 ms). Run: python bench/bench_sensors.py"""
import time

import numpy as np
import pybullet as p

from sim.digit import DigitModel, digit_image, gel_penetration
from sim.skin import SkinModel


def per_call_ms(fn, repeats: int) -> float:
    """Median over 5 batches, in ms per call (the median shrugs off other processes on the machine)."""
    fn()
    batches = []
    for _ in range(5):
        start = time.perf_counter()
        for _ in range(repeats):
            fn()
        batches.append((time.perf_counter() - start) / repeats * 1e3)
    return float(np.median(batches))


def patch(normal, shear_x, half=6.0):
    return np.array([[sx * half, sy * half, normal / 4, shear_x / 4, 0.0] for sx in (-1, 1) for sy in (-1, 1)])


def bench_skin():
    model = SkinModel(instance=1, noise=True, seed=0)
    rot = np.eye(3)
    t = [0.0]

    def read(contacts):
        t[0] += 0.01
        return lambda: model.read(contacts, finger_rot=rot, t=t[0])

    cases = {
        "no contact": np.zeros((0, 5)),
        "1 point": np.array([[1.0, -2.0, 2.0, 0.5, 0.0]]),
        "4-corner grasp patch": patch(20.0, 2.0),
        "8 points": np.vstack([patch(20.0, 2.0), patch(4.0, 0.5, half=3.0)]),
    }
    print(f"AnySkin ({len(model._pos)} dipoles), target <= 0.2 ms per reading")
    for name, contacts in cases.items():
        print(f"  {name:24s} {per_call_ms(read(contacts), 2000):7.3f} ms")


def bench_digit():
    client = p.connect(p.DIRECT)
    pad = p.createCollisionShape(p.GEOM_BOX, halfExtents=[0.012, 0.01, 0.005], physicsClientId=client)
    finger = p.createMultiBody(0, pad, basePosition=[0, 0, -0.005], physicsClientId=client)
    ball = p.createCollisionShape(p.GEOM_SPHERE, radius=0.006, physicsClientId=client)
    p.createMultiBody(0, ball, basePosition=[0.002, 0.001, 0.005], physicsClientId=client)  # 1 mm deep
    face = p.createCollisionShape(p.GEOM_BOX, halfExtents=[0.03, 0.03, 0.01], physicsClientId=client)
    for i in range(20):  # clutter elsewhere in the world
        p.createMultiBody(0, face, basePosition=[0.1 + 0.07 * i, 0.3, 0.01], physicsClientId=client)
    model, gel = DigitModel(seed=0), ([0, 0, 0], [0, 0, 0, 1])
    pen = gel_penetration(client, *gel, ignore_body_ids=(finger,))
    rng = np.random.default_rng(0)
    rows, cols = model.params.rays
    print(f"DIGIT ({rows} x {cols} rays), target <= 10 ms per frame")
    print(f"  {'gel_penetration':24s} {per_call_ms(lambda: gel_penetration(client, *gel, (finger,)), 30):7.3f} ms")
    print(f"  {'digit_image (noisy)':24s} {per_call_ms(lambda: digit_image(pen, rng), 30):7.3f} ms")
    print(f"  {'digit_image, no contact':24s} {per_call_ms(lambda: digit_image(np.zeros_like(pen), rng), 30):7.3f} ms")
    print(f"  {'DigitModel.read (128px)':24s} {per_call_ms(lambda: model.read(client, *gel, (finger,)), 30):7.3f} ms")
    p.disconnect(client)


if __name__ == "__main__":
    bench_skin()
    bench_digit()
