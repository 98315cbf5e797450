"""Behaviour of m3l_eval/HandCube-v0, HandEgg-v0, HandPen-v0: API, touch, factors,
reward and success, bad options."""

import gymnasium as gym
import mujoco
import numpy as np
import pytest
from rollouts import rollout

from m3l_eval.envs import hand, hand_scene
from m3l_eval.envs.options import OptionError

IDS = {"cube": "m3l_eval/HandCube-v0", "egg": "m3l_eval/HandEgg-v0", "pen": "m3l_eval/HandPen-v0"}
TASKS = tuple(IDS)


@pytest.fixture(scope="module")
def envs():
    made = {task: gym.make(env_id) for task, env_id in IDS.items()}
    yield made
    for env in made.values():
        env.close()


def _links_in_contact(env, penetrating_only=False):
    """Touch links with an active contact (optionally only penetrating ones), from the solver's list."""
    u = env.unwrapped
    d = u.data
    links = set()
    for i in range(d.ncon):
        if d.contact.efc_address[i] < 0 or (penetrating_only and d.contact.dist[i] >= 0):
            continue
        for g in d.contact.geom[i]:
            if u.touch.geom_link[g] >= 0:
                links.add(hand_scene.TOUCH_LINKS[u.touch.geom_link[g]].link)
    return links


def _lit_links(env, tactile):
    return {link.link for link in hand_scene.TOUCH_LINKS if np.any(env.unwrapped.touch.link_block(tactile, link.link))}


# ---- API ------------------------------------------------------------------------------------------

def test_spaces_episode_length_and_no_early_termination(envs):
    env = envs["cube"]
    obs, info = env.reset(seed=0)
    assert obs["image"].shape == (64, 64, 3) and obs["image"].dtype == np.uint8
    assert obs["tactile"].shape == (3, 32, 32) and obs["tactile"].dtype == np.float32
    assert env.action_space.shape == (20,) and env.action_space.low.min() == -1 and env.action_space.high.max() == 1
    assert env.spec.max_episode_steps == 100
    rng = np.random.default_rng(0)
    for t in range(100):
        _, _, terminated, truncated, info = env.step(rng.uniform(-1, 1, 20).astype(np.float32))
        assert not terminated and "is_success" in info and "rotation_error" in info
        assert truncated == (t == 99)


def test_actions_map_to_the_actuators_control_range(envs):
    env = envs["egg"]
    env.reset(seed=0)
    u = env.unwrapped
    low, high = u.model.actuator_ctrlrange.T
    for action, expected in ((-np.ones(20), low), (np.ones(20), high), (np.zeros(20), (low + high) / 2)):
        env.step(action.astype(np.float32))
        np.testing.assert_allclose(u.data.ctrl, expected)
    # 20 physics steps of 2 ms per action
    t0 = u.data.time
    env.step(np.zeros(20, dtype=np.float32))
    assert u.data.time - t0 == pytest.approx(20 * 0.002)


def test_state_observation_is_optional():
    env = gym.make(IDS["pen"], obs_keys=("image", "tactile", "state"))
    obs, _ = env.reset(seed=0)
    assert obs["state"].shape == (hand.STATE_SIZE,) and obs["state"].dtype == np.float32
    np.testing.assert_allclose(obs["state"][-4:], hand.TARGET_QUAT, rtol=1e-6)
    np.testing.assert_allclose(obs["state"][48:51], env.unwrapped.object_position(), rtol=1e-6)
    env.close()


# ---- touch ----------------------------------------------------------------------------------------

def _links_touching_object(env):
    u = env.unwrapped
    d = u.data
    links = set()
    for i in range(d.ncon):
        g1, g2 = d.contact.geom[i]
        if u._obj_geom in (g1, g2) and d.contact.dist[i] < 0:
            other = g2 if g1 == u._obj_geom else g1
            if u.touch.geom_link[other] >= 0:
                links.add(hand_scene.TOUCH_LINKS[u.touch.geom_link[other]].link)
    return links


@pytest.mark.parametrize("task", TASKS)
def test_tactile_lights_where_the_object_rests_and_nothing_that_touches_nothing(envs, task):
    env = envs[task]
    obs, _ = env.reset(seed=3)
    tactile = obs["tactile"]
    supports = _links_touching_object(env)
    # Cube and egg settle on the palm; the pen bridges the first finger and the little finger's metacarpal.
    assert supports >= ({"ffproximal", "lfmetacarpal"} if task == "pen" else {"palm"})
    for link in supports:
        assert np.any(env.unwrapped.touch.link_block(tactile, link)[2] > 0), f"{link} carries the object"
    lit = _lit_links(env, tactile)
    assert lit <= _links_in_contact(env), f"links lit without any contact: {lit - _links_in_contact(env)}"
    assert _links_in_contact(env, penetrating_only=True) <= lit
    assert len(lit) < len(hand_scene.TOUCH_LINKS) // 2
    # Nothing outside the 17 link blocks is ever written.
    mask = np.zeros((32, 32), bool)
    for link in hand_scene.TOUCH_LINKS:
        mask[link.row: link.row + 3, link.col: link.col + 3] = True
    assert not np.any(tactile[:, ~mask])


SMALL_HALF = 0.012  # a 24 mm cube fits on the palm between the thumb base and the little finger's metacarpal


@pytest.fixture
def small_cube(envs):
    env = envs["cube"]
    u = env.unwrapped
    env.reset(seed=0)
    saved = u.model.geom_size[u._obj_geom].copy()
    u.model.geom_size[u._obj_geom] = SMALL_HALF
    yield env
    u.model.geom_size[u._obj_geom] = saved
    env.reset(seed=0)


def _press_on_palm(env, along, velocity=(0.0, 0.0, 0.0)):
    """Put the cube 0.2 mm into the palm at palm-frame height `along` (body z), moving with
    `velocity` in palm axes (right = x, up = z), and return the palm's block of a fresh read-out."""
    u = env.unwrapped
    m, d = u.model, u.data
    palm = m.body("robot0:palm").id
    rot, origin = d.xmat[palm].reshape(3, 3), d.xpos[palm]
    a, v = u._obj_qpos, u._obj_dof
    d.qpos[a: a + 3] = origin + rot @ np.array([0.0, -0.0111 - SMALL_HALF + 2e-4, along])
    quat = np.zeros(4)
    mujoco.mju_mat2Quat(quat, rot.flatten())
    d.qpos[a + 3: a + 7] = quat
    d.qvel[:] = 0
    d.qvel[v: v + 3] = rot @ np.asarray(velocity, float)
    mujoco.mj_forward(m, d)
    return u.touch.link_block(u.tactile(), "palm")


def test_tactile_cell_follows_where_the_object_presses_the_palm(small_cube):
    """A small cube pressed on the palm at the finger end, the middle and the wrist end lights the
    palm's row 0, 1 and 2 of its middle column, with its normal force, and nothing else of the palm."""
    env = small_cube
    u = env.unwrapped
    m, d = u.model, u.data
    palm_geoms = {m.geom("robot0:C_palm0").id, m.geom("robot0:C_palm1").id}
    rows = []
    for along in (0.072, 0.038, 0.004):  # palm frame z of the press: finger end, middle, wrist end
        block = _press_on_palm(env, along)
        lit = np.argwhere(block[2] > 0)
        assert len(lit) == 1 and lit[0][1] == 1, block[2]
        assert np.all(block[:, ~(block[2] > 0)] == 0)
        rows.append(int(lit[0][0]))
        # The cell holds the sign-log of the solver's normal force (N) of the cube on the palm.
        force, normal = np.zeros(6), 0.0
        for i in range(d.ncon):
            if set(d.contact.geom[i]) & palm_geoms and u._obj_geom in d.contact.geom[i]:
                mujoco.mj_contactForce(m, d, i, force)
                normal += force[0]
        assert normal > 0.05
        assert np.expm1(block[2].max()) == pytest.approx(normal, rel=1e-5)
    assert rows == [0, 1, 2]


def test_tactile_shear_follows_the_way_the_object_slides(small_cube):
    """Friction drags the palm along with a sliding object: shear x follows sliding along the palm's
    right axis, shear y sliding towards the fingers (gravity adds a constant part on the tilted palm)."""
    env = small_cube
    sx = {sign: _press_on_palm(env, 0.038, (sign * 0.05, 0, 0))[0].sum() for sign in (1, -1)}
    sy = {sign: _press_on_palm(env, 0.038, (0, 0, sign * 0.05))[1].sum() for sign in (1, -1)}
    assert sx[1] > 0.1 and sx[-1] < -0.1
    assert sy[1] > 0.1 and sy[1] - sy[-1] > 0.2


def test_closing_the_fingers_on_the_object_lights_the_fingers_that_touch_it(envs):
    env = envs["cube"]
    env.reset(seed=0)
    u = env.unwrapped
    names = [u.model.actuator(i).name for i in range(u.model.nu)]
    close = np.array([1.0 if any(j in n for j in ("J0", "J1", "J2")) and "WR" not in n else 0.0 for n in names])
    for _ in range(5):
        obs, *_ = env.step(close.astype(np.float32))
    lit = _lit_links(env, obs["tactile"])
    fingers_on_object = _links_touching_object(env)
    fingers_on_object.discard("palm")
    assert fingers_on_object, "closing the fingers must bring some onto the cube"
    assert fingers_on_object <= lit
    assert lit <= _links_in_contact(env)
    assert len(lit) < len(hand_scene.TOUCH_LINKS)


# ---- factors --------------------------------------------------------------------------------------

@pytest.mark.parametrize("task", TASKS)
def test_default_factors_leave_the_episode_identical(envs, task):
    env = envs[task]
    actions = np.random.default_rng(1).uniform(-1, 1, size=(3, 20)).astype(np.float32)
    clean = rollout(env, 11, actions)
    yaw = env.unwrapped._factors["initial_yaw"]
    explicit = rollout(env, 11, actions, options={
        "camera": {"azimuth": 0.0, "elevation": 0.0, "distance": 1.0, "lookat": [0, 0, 0]},
        "object_colour": "train", "initial_yaw": yaw})
    for a, b in zip(clean, explicit):
        assert np.array_equal(a["image"], b["image"]) and np.array_equal(a["tactile"], b["tactile"])
    if task == "pen":  # the flat training colour given as an RGBA draws the same pen
        _, info = env.reset(seed=11)
        assert info["factors"]["object_rgba"] == list(hand.COLOURS["pen"]["train"])
        rgba, _ = env.reset(seed=11, options={"object_rgba": list(hand.COLOURS["pen"]["train"])})
        assert np.array_equal(rgba["image"], clean[0]["image"])


def test_default_camera_is_the_reference_free_camera_view(envs):
    env = envs["cube"]
    obs, _ = env.reset(seed=0)
    u = env.unwrapped
    renderer = mujoco.Renderer(u.model, 64, 64)
    free = mujoco.MjvCamera()
    free.distance, free.azimuth, free.elevation = 0.5, 55.0, -25.0
    free.lookat[:] = (1.0, 0.96, 0.14)
    option = mujoco.MjvOption()
    option.geomgroup[:] = 0
    option.geomgroup[:3] = 1
    option.sitegroup[:] = 0
    renderer.update_scene(u.data, camera=free, scene_option=option)
    assert np.abs(renderer.render().astype(int) - obs["image"]).max() <= 1
    renderer.close()


def test_simplified_visual_meshes_stay_close_to_the_full_ones(envs):
    full = gym.make(IDS["cube"], mesh_detail="full")
    fast, _ = envs["cube"].reset(seed=2)
    detailed, _ = full.reset(seed=2)
    assert np.array_equal(fast["tactile"], detailed["tactile"])  # visual geoms only: physics untouched
    diff = np.abs(fast["image"].astype(int) - detailed["image"])
    assert 0 < diff.mean() < 3.0 and (diff.max(axis=-1) > 30).mean() < 0.03
    faces = [int(u.model.mesh_facenum.sum()) for u in (envs["cube"].unwrapped, full.unwrapped)]
    assert faces[0] < faces[1] / 5
    full.close()


def _object_pixels(clean, other):
    return np.any(clean != other, axis=-1)


@pytest.mark.parametrize("task", TASKS)
def test_heldout_colours_recolour_the_object(envs, task):
    env = envs[task]
    clean, _ = env.reset(seed=5)
    seen = []
    for name, rgba in hand.HELDOUT_COLOURS.items():
        obs, info = env.reset(seed=5, options={"object_colour": f"heldout:{name}"})
        assert info["factors"]["object_colour"] == f"heldout:{name}"
        assert info["factors"]["object_rgba"] == list(rgba) and info["factors"]["object_texture"] is None
        changed = _object_pixels(clean["image"], obs["image"])
        assert 10 <= changed.sum() < 0.25 * changed.size  # the object's pixels, not the scene
        assert np.array_equal(obs["tactile"], clean["tactile"])
        # The object's pixels now carry the colour: the dominant channel of the rgba dominates there.
        pixels = obs["image"][changed].astype(float)
        assert np.argmax(pixels.mean(axis=0)) == int(np.argmax(rgba[:3]))
        seen.append(obs["image"])
    for i in range(len(seen)):
        for j in range(i):
            assert not np.array_equal(seen[i], seen[j])


def test_heldout_colours_differ_from_every_training_look(envs):
    train_pen = np.array(hand.COLOURS["pen"]["train"][:3])
    for rgba in hand.HELDOUT_COLOURS.values():
        assert np.linalg.norm(np.array(rgba[:3]) - train_pen) > 0.4
        assert np.linalg.norm(np.array(rgba[:3]) - 0.93) > 0.4  # nor the white hand
    assert "train" not in hand.HELDOUT_COLOURS
    # The textured training look of cube and egg is replaced, not tinted, by a held-out colour.
    env = envs["cube"]
    _, info = env.reset(seed=0)
    assert info["factors"]["object_texture"] == "block.png" and info["factors"]["object_rgba"] is None
    assert env.unwrapped.model.geom_matid[env.unwrapped._obj_geom] == env.unwrapped._train_matid
    env.reset(seed=0, options={"object_colour": "heldout:green"})
    u = env.unwrapped
    assert u.model.mat_texid[u.model.geom_matid[u._obj_geom]].max() == -1
    # "heldout" draws from the held-out set with the episode's seed, and only from it.
    drawn = {env.reset(seed=s, options={"object_colour": "heldout"})[1]["factors"]["object_colour"] for s in range(40)}
    assert drawn == {f"heldout:{n}" for n in hand.HELDOUT_COLOURS}


def test_custom_rgba_is_drawn_and_echoed(envs):
    env = envs["pen"]
    clean, _ = env.reset(seed=2)
    blue, info = env.reset(seed=2, options={"object_rgba": [0.1, 0.1, 0.9, 1.0]})
    changed = _object_pixels(clean["image"], blue["image"])
    assert changed.sum() >= 10
    assert blue["image"][changed][:, 2].mean() > blue["image"][changed][:, 1].mean()
    assert info["factors"]["object_colour"] == "custom" and info["factors"]["object_rgba"] == [0.1, 0.1, 0.9, 1.0]


@pytest.mark.parametrize("task", ["cube", "egg"])
def test_initial_yaw_overrides_the_random_yaw(envs, task):
    env = envs[task]
    u = env.unwrapped
    _, drawn = env.reset(seed=6)
    q_drawn = u.object_quat()
    _, given = env.reset(seed=6, options={"initial_yaw": drawn["factors"]["initial_yaw"] + 1.0})
    assert given["factors"]["initial_yaw"] == pytest.approx(drawn["factors"]["initial_yaw"] + 1.0)
    # Same noise draws, another orientation: the object turned by about 1 rad about z.
    assert given["factors"]["initial_position_noise"] == drawn["factors"]["initial_position_noise"]
    relative = hand.quat_mul(u.object_quat(), np.array([q_drawn[0], *-q_drawn[1:]]))
    angle = 2 * np.arccos(min(1.0, abs(relative[0])))
    assert angle == pytest.approx(1.0, abs=0.15)
    yaws = {round(env.reset(seed=s)[1]["factors"]["initial_yaw"], 6) for s in range(10)}
    assert len(yaws) == 10 and all(-np.pi <= y <= np.pi for y in yaws)


def test_pen_starts_without_random_yaw_and_takes_an_optional_one(envs):
    env = envs["pen"]
    u = env.unwrapped
    quats = []
    for seed in (0, 1, 2):
        _, info = env.reset(seed=seed)
        assert info["factors"]["initial_yaw"] == 0.0
        quats.append(u.data.qpos[u._obj_qpos + 3: u._obj_qpos + 7].copy())
    _, info = env.reset(seed=0, options={"initial_yaw": 0.8})
    assert info["factors"]["initial_yaw"] == 0.8
    # The yaw turns the pen about the vertical: its axis' heading moves by ~0.8 rad.
    heading = []
    for options in (None, {"initial_yaw": 0.8}):
        env.reset(seed=0, options=options)
        axis = u.data.xmat[u._obj_body].reshape(3, 3)[:, 2]
        heading.append(np.arctan2(axis[1], axis[0]))
    assert abs(np.angle(np.exp(1j * (heading[1] - heading[0])))) == pytest.approx(0.8, abs=0.2)


def test_options_do_not_shift_the_episode_draws(envs):
    env = envs["cube"]
    _, a = env.reset(seed=9)
    _, b = env.reset(seed=9, options={"object_colour": "heldout", "camera": {"azimuth": 10}})
    _, c = env.reset(seed=9, options={"initial_yaw": 0.3, "object_rgba": [1, 0, 0, 1]})
    assert a["factors"]["initial_position_noise"] == b["factors"]["initial_position_noise"] == \
        c["factors"]["initial_position_noise"]
    assert a["factors"]["initial_yaw"] == b["factors"]["initial_yaw"]


@pytest.mark.parametrize("options, message", [
    ({"camera": {"distance": -1.0}}, "distance"),
    ({"camera": {"zoom": 2}}, "unknown camera key"),
    ({"object_colour": "mauve"}, "unknown object_colour"),
    ({"object_colour": "heldout:mauve"}, "unknown object_colour"),
    ({"object_rgba": [1.0, 0.0, 0.0]}, "object_rgba"),
    ({"object_rgba": [2.0, 0.0, 0.0, 1.0]}, "[0, 1]"),
    ({"object_rgba": [1, 0, 0, 1], "object_colour": "heldout:red"}, "not both"),
    ({"initial_yaw": "north"}, "initial_yaw"),
    ({"initial_yaw": float("nan")}, "initial_yaw"),
    ({"object_color": "train"}, "unknown reset option"),
])
def test_bad_reset_options_raise_a_clear_error(envs, options, message):
    with pytest.raises(OptionError) as err:
        envs["egg"].reset(seed=0, options=options)
    assert message in str(err.value)
    assert "\n" not in str(err.value)


# ---- reward and success -----------------------------------------------------------------------------

@pytest.mark.parametrize("task", TASKS)
def test_reward_and_success_follow_the_rotation_error(envs, task):
    env = envs[task]
    u = env.unwrapped
    env.reset(seed=1)
    a = u._obj_qpos
    if task == "pen":  # z rotation is ignored: Euler (0, 0, any) reaches the target, Euler x 0.3 does not
        goal, tilted = hand.quat_from_euler_xyz([0.0, 0.0, 0.7]), hand.quat_from_euler_xyz([0.3, 0.0, 0.7])
    else:  # 0.3 rad about x away from the target
        goal = hand.TARGET_QUAT.copy()
        tilted = hand.quat_mul(goal, np.array([np.cos(0.15), np.sin(0.15), 0.0, 0.0]))
    u.data.qpos[a + 3: a + 7] = goal
    mujoco.mj_forward(u.model, u.data)
    assert u.rotation_error() == pytest.approx(0.0, abs=1e-6)
    assert hand.rotation_error(tilted, hand.TARGET_QUAT, u.object.ignore_z_rotation) == pytest.approx(0.3, abs=1e-6)
    # Through a real step: hold the object still at the goal, lifted clear of the hand (gravity
    # compensated, no velocity).
    u.model.body_gravcomp[u._obj_body] = 1.0
    try:
        u.data.qpos[a + 2] += 0.15
        u.data.qpos[a + 3: a + 7] = goal
        u.data.qvel[:] = 0
        _, reward, terminated, _, info = env.step(np.zeros(20, dtype=np.float32))
    finally:
        u.model.body_gravcomp[u._obj_body] = 0.0
    assert info["is_success"] and info["rotation_error"] < hand.SUCCESS_ROTATION and not terminated
    assert reward == pytest.approx(-info["rotation_error"] + hand.SUCCESS_BONUS)
    u.data.qpos[a + 3: a + 7] = tilted
    u.data.qvel[:] = 0
    _, reward, _, _, info = env.step(np.zeros(20, dtype=np.float32))
    assert not info["is_success"] and reward == pytest.approx(-info["rotation_error"]) and reward < -0.1


def test_rotation_error_matches_the_reference_definition():
    rng = np.random.default_rng(0)
    target = hand.TARGET_QUAT
    for _ in range(50):
        q = rng.normal(size=4)
        q /= np.linalg.norm(q)
        diff = hand.quat_mul(q, np.array([target[0], *-target[1:]]) / np.linalg.norm(target))
        expected = np.arccos(np.clip(2 * diff[0] ** 2 - 1, -1, 1))  # the angle of the relative rotation
        assert hand.rotation_error(q, target) == pytest.approx(expected, abs=1e-9)
        assert hand.rotation_error(-q, target) == pytest.approx(expected, abs=1e-9)  # q and -q: one rotation
    # Ignoring z: any rotation about z on top of the target reaches it; a tilt does not.
    assert hand.rotation_error(hand.quat_mul(hand_scene.yaw_quat(1.3), target), target, ignore_z=True) < 1e-6
    assert hand.rotation_error(hand.quat_mul(hand_scene.yaw_quat(1.3), target), target) == pytest.approx(1.3)
    assert 2 * np.arccos(target[0]) == pytest.approx(2.0034, abs=1e-3)
