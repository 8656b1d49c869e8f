"""The insertion expert (plug, usb): it succeeds by touch, is deterministic, and is blind without touch."""
import numpy as np
import pytest

from sim.env import make_env
from sim.expert import run_episode
from sim.experts import make_expert
from sim.experts.insertion import (CAUGHT_STEPS, LOCAL_RADIUS, SAME_SPOT, SEARCH, STALL_STEPS, Slides, Spiral, Sweep,
                                    spiral_point)
from sim.tasks.geom import MM
from sim.probe import balanced_accuracy, fit_logistic

# Two configurations per task that the full expert solves quickly (a small estimate error): the test checks
# that the whole loop (touch, search, push) works through the real physics, not the success rate.
CASES = {"plug": (4, 7), "usb": (0, 2)}


@pytest.fixture(scope="module", params=sorted(CASES))
def env(request):
    e = make_env(request.param, sensors=(), camera_hz=0)
    yield e
    e.close()


def test_expert_inserts_two_configurations(env):
    for seed in CASES[env.task.name]:
        config = env.task.sample_config(np.random.default_rng(seed))
        r = run_episode(env, config, seed)
        assert r["success"], f"{env.task.name} seed {seed}: {r['failure']} after {r['steps']} steps"
        assert "search" in r["phases"] and r["phases"][-1] == "insert"


def test_same_seed_same_actions(env):
    config = env.task.sample_config(np.random.default_rng(3))
    runs = []
    for _ in range(2):
        obs, info = env.reset(config=config, seed=3)
        expert = make_expert(env, seed=3)
        expert.reset(obs, info)
        actions = []
        for _ in range(30):
            actions.append(expert.act(obs))
            obs, *_ = env.step(actions[-1])
        runs.append(np.array(actions))
    np.testing.assert_array_equal(runs[0], runs[1])


def test_no_touch_expert_never_searches(env):
    config = env.task.sample_config(np.random.default_rng(CASES[env.task.name][0]))
    obs, info = env.reset(config=config, seed=1)
    expert = make_expert(env, seed=1, touch=False)
    expert.reset(obs, info)
    phases = set()
    for _ in range(60):
        obs, _, term, trunc, _ = env.step(expert.act(obs))
        phases.add(expert.phase)
        if term or trunc:
            break
    assert phases <= {"approach", "descend", "push"}, phases  # it lowers and pushes; it never feels around


def test_expert_speeds_are_a_careful_operator(env):
    """Free-space moves at most ~5 cm/s, the gripper stays closed, rotations small."""
    obs, info = env.reset(config=env.task.sample_config(np.random.default_rng(0)), seed=0)
    expert = make_expert(env, seed=0)
    expert.reset(obs, info)
    for _ in range(20):
        a = expert.act(obs)
        assert np.linalg.norm(a[:3]) <= 0.05 / 10 + 1e-9 and a[6] == 1.0 and np.linalg.norm(a[3:6]) < 0.04
        obs, *_ = env.step(a)


def test_spiral_turns_are_one_pitch_apart():
    pitch = 0.9e-3
    a, b = spiral_point(4 * np.pi, pitch), spiral_point(6 * np.pi, pitch)
    assert np.isclose(np.linalg.norm(b) - np.linalg.norm(a), pitch)
    s = Spiral(np.zeros(2), radius=2e-3, pitch=pitch)
    walked = 0
    while s.advance(1e-4):
        walked += 1
    assert np.linalg.norm(s.point()) > 2e-3 and walked > 10


def test_sweep_starts_along_its_heading_slides_straight_and_turns_back_in_at_the_edge():
    first = np.array([np.cos(0.3), np.sin(0.3)])
    sweep = Sweep(np.zeros(2), radius=6 * MM, heading=first, rng=np.random.default_rng(0))
    step, points, headings = 2 * MM, [], []
    for _ in range(2000):
        headings.append(sweep.heading.copy())
        sweep.advance(step)
        points.append(sweep.point().copy())
    points, headings = np.array(points), np.array(headings)
    turned = np.any(headings[1:] != headings[:-1], axis=1)  # advance i turned
    assert 0.1 < turned.mean() < 0.6  # mostly straight: the next move is the one the hand is making
    r = np.linalg.norm(points, axis=1)
    assert np.allclose(points[:3], np.outer([1, 2, 3], first * step))  # the first slide: along the given heading
    assert r.max() <= 6 * MM + step  # never past the radius
    out = points[:-1][turned] / r[:-1][turned, None]  # where it turned: it heads back in, within 60 deg
    assert np.all((headings[1:][turned] * out).sum(1) < -0.49)
    # it covers the disc: every point within 5 mm is passed within half a millimetre
    grid = np.stack(np.meshgrid(*2 * [np.linspace(-5, 5, 21) * MM]), -1).reshape(-1, 2)
    grid = grid[np.linalg.norm(grid, axis=1) <= 5 * MM]
    start = np.r_[[np.zeros(2)], points[:-1]]
    fine = start[:, None] + np.linspace(0, 1, 8)[None, :, None] * (points - start)[:, None]  # along each slide
    near = np.min(np.linalg.norm(fine.reshape(-1, 1, 2) - grid[None], axis=2), axis=0)
    assert np.all(near < 0.5 * MM)


def test_probe_logistic_regression_separates_and_scores():
    rng = np.random.default_rng(0)
    y = rng.random(400) < 0.2  # imbalanced, as free vs pressed is
    x = rng.normal(size=(400, 3)) + 3.0 * y[:, None] * np.array([1.0, 0, 0])
    predict = fit_logistic(x, y)
    assert balanced_accuracy(y, predict(x)) > 0.9
    assert balanced_accuracy(y, np.zeros(400, bool)) == 0.5
    assert np.isnan(balanced_accuracy(np.ones(5, bool), np.ones(5, bool)))


@pytest.fixture
def usb_searching():
    """A usb expert just after its first touch (at the reset pose, for the search rules alone), and its TCP."""
    env = make_env("usb", sensors=(), camera_hz=0)
    obs, info = env.reset(config=env.task.sample_config(np.random.default_rng(0)), seed=0)
    expert = make_expert(env, seed=0)
    expert.reset(obs, info)
    yield expert, env.world.tcp_pose()[0]
    env.close()


def test_usb_search_lifts_when_held_back_sideways(usb_searching):
    """A shell held back by more than the usb drag force (a rim edge) is lifted off, not dragged on into the rim."""
    expert, tcp = usb_searching
    expert._start_search(tcp)
    expert._search_step(tcp, tcp + [0.1 * MM, 0.0, 0.0])  # a free arm's lag
    assert expert.phase == "search"
    expert._search_step(tcp, tcp + [1.0 * MM, 0.0, 0.0])  # 8 N sideways against the 3.5 N usb allows
    assert expert.phase == "lift"


def test_usb_search_takes_a_small_dip_below_the_face_for_the_port(usb_searching):
    """The dip is measured from the height the shell has been riding at, not from the first touch."""
    expert, tcp = usb_searching
    expert._start_search(tcp - [0, 0, 0.1 * MM])  # first touch 0.1 mm lower than the shell then rides
    for _ in range(5):
        expert._search_step(tcp, tcp)
    assert expert.phase == "search"
    expert._search_step(tcp - [0, 0, 0.08 * MM], tcp)  # above the first touch, below the face by more than the dip
    assert expert.phase == "insert"


def test_usb_feels_around_a_false_dip_instead_of_pushing_it_again(usb_searching):
    """A dip whose push stalled starts a local spiral there; the same dip does not end it, one further on does."""
    expert, tcp = usb_searching
    expert._start_search(tcp)
    for _ in range(5):
        expert._search_step(tcp, tcp)
    dip = tcp - [0, 0, 0.1 * MM]  # a shell end tilted into the port from the side
    expert._search_step(dip, dip)
    assert expert.phase == "insert"
    for _ in range(STALL_STEPS + 1):  # pushing, going no deeper
        if expert.phase == "insert":
            expert._insert_step(dip)
    assert expert.phase == "search" and expert.path.radius == LOCAL_RADIUS
    expert._search_step(dip, dip)  # still on that dip
    assert expert.phase == "search"
    further = dip + [2 * SAME_SPOT, 0, 0]
    expert._search_step(further, further)
    assert expert.phase == "insert"


def test_usb_expert_inserts_where_it_pushed_a_tilted_shell_over_and_over():
    """Seed 15: the shell 1-3 mm along x from the port dipped, was pushed, lifted and skipped, until the time ran out."""
    env = make_env("usb", sensors=(), camera_hz=0)
    r = run_episode(env, env.task.sample_config(np.random.default_rng(15)), 15)
    env.close()
    assert r["success"], f"{r['failure']} after {r['steps']} steps"


def test_slides_go_straight_through_their_corners_and_are_then_used_up():
    slides = Slides([np.array([3.0, 0.0]), np.array([-3.0, 0.0])], start=np.zeros(2))
    points = []
    while slides.advance(0.5):
        points.append(slides.point().copy())
    xs = np.array(points)[:, 0]
    assert np.all(np.array(points)[:, 1] == 0.0) and np.isclose(xs.max(), 3.0) and len(points) == 17
    assert np.all(np.diff(xs[:6]) > 0) and np.all(np.diff(xs[6:]) < 0)  # out along +x, then back through the start


def test_plug_feels_around_a_catch_on_the_face_before_searching_on():
    """Held off its path on the face (a rim or a plate seam), the plug pushes, then slides along the slots' long
    axis (the fixture's y as it sees it) both ways from the spot, then spirals locally there."""
    env = make_env("plug", sensors=(), camera_hz=0)
    obs, info = env.reset(config=env.task.sample_config(np.random.default_rng(0)), seed=0)
    expert = make_expert(env, seed=0)
    expert.reset(obs, info)
    tcp = env.world.tcp_pose()[0]
    expert._start_search(tcp)
    big = expert.path
    held = tcp + [2.0 * MM, 0.0, 0.0]  # 2 mm off its path's point, at the touch height: not a dip
    for _ in range(CAUGHT_STEPS):
        expert._search_step(held, held)
    assert expert.phase == "insert"
    for _ in range(STALL_STEPS + 1):  # pushing, going no deeper
        if expert.phase == "insert":
            expert._insert_step(held)
    env.close()
    assert expert.phase == "search" and expert.main is big
    along = np.array([-expert.axis[1], expert.axis[0]]) * SEARCH["plug"]["groove"]
    np.testing.assert_allclose(expert.path.corners, [held[:2] + along, held[:2] - along])
    local, = expert.feel
    assert local.radius == LOCAL_RADIUS
    np.testing.assert_allclose(local.centre, held[:2])


def test_usb_expert_inserts_where_dragging_on_forced_the_rim():
    """Seed 37: the shell half over the port, dragged on at a rim edge, went 0.53 mm deep before the drag limit."""
    env = make_env("usb", sensors=(), camera_hz=0)
    r = run_episode(env, env.task.sample_config(np.random.default_rng(37)), 37)
    env.close()
    assert r["success"], f"{r['failure']} after {r['steps']} steps"


def test_plug_search_keeps_its_direction_from_step_to_step():
    """What a policy can imitate: the first move along the fixture's x axis as the expert sees it, and about half
    the search moves on within 25 deg of the last (seed 26: 71 %, the chamfers' catches turning the rest; seed 15
    on the 2 mm chamfers: 53 %; seed 6 before the chamfers: 61 %, and the spiral's on it 11 %). The wide lead-ins
    take most episodes in within a few search steps: seed 26 is one of the few that searches for a while."""
    env = make_env("plug", sensors=(), camera_hz=0)
    obs, info = env.reset(config=env.task.sample_config(np.random.default_rng(26)), seed=26)
    expert = make_expert(env, seed=26)
    expert.reset(obs, info)
    moves, done = [], False
    while not done:
        action = expert.act(obs)
        if expert.phase == "search":
            moves.append(action[:2] / np.linalg.norm(action[:2]))
        obs, _, terminated, truncated, _ = env.step(action)
        done = terminated or truncated
    env.close()
    moves = np.array(moves)
    assert len(moves) > 25, "seed 26 searches for a while"
    assert moves[0] @ expert.axis > np.cos(np.radians(35))
    assert np.mean(np.sum(moves[1:] * moves[:-1], axis=1) > np.cos(np.radians(25))) > 0.5


def test_usb_shell_pressed_on_a_lead_in_rests_on_its_slope():
    """Seed 6's no-touch expert lands the shell 3 mm off its port, on the lead-in's slope, and presses there.
    Pinched between the arm's heavy fingers, a 10 g shell sank 0.52 mm into the slope (the check calls that
    forced); the stick's solver mass keeps it on the surface."""
    env = make_env("usb", sensors=(), camera_hz=0)
    obs, info = env.reset(config=env.task.sample_config(np.random.default_rng(6)), seed=6)
    expert = make_expert(env, seed=6, touch=False)
    expert.reset(obs, info)
    for _ in range(120):
        obs, _, term, trunc, _ = env.step(expert.act(obs))
        if term or trunc:
            break
    assert env.task.scene.max_pen < 0.2 * MM, env.task.scene.max_pen / MM
    assert env.task.scene.status() == (False, None) and env.task.scene.measure()["depth"] > 1 * MM  # on the slope
    env.close()
