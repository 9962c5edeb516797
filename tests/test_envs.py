"""The image-observation wrapper and the task variants."""

import math

import numpy as np
import pytest

from studio.core.errors import StudioError
from studio.envs import make_env, to_observation


def test_pendulum_starts_hanging_and_runs_400_steps():
    env = make_env("pendulum")
    thetas = []
    for seed in range(5):
        _, info = env.reset(seed=seed)
        theta, theta_dot = info["state"]  # the exact physics state, theta 0 upright
        np.testing.assert_array_equal(info["state"], env.unwrapped.state)
        thetas.append(abs(abs(math.atan2(math.sin(theta), math.cos(theta))) - math.pi))
        assert -1.0 <= theta_dot <= 1.0
    assert max(thetas) < 0.4  # within 4 sigma of hanging straight down
    steps, done = 0, False
    while not done:
        _, _, terminated, truncated, _ = env.step(np.zeros(1, np.float32))
        steps += 1
        done = terminated or truncated
    assert steps == 400


def test_observation_is_64x64_gray_in_unit_range():
    for name in ("pendulum", "mountaincar"):
        env = make_env(name)
        obs, _ = env.reset(seed=0)
        assert obs.shape == (64, 64) and obs.dtype == np.float32
        assert 0.0 <= obs.min() and obs.max() <= 1.0 and obs.min() < 0.9  # something is drawn


def test_frame_shows_the_state_after_the_step():
    env = make_env("pendulum")
    env.reset(seed=0)
    env.unwrapped.state = np.array([0.3, 0.0])  # near upright, falling to the right
    before = env.unwrapped.state.copy()
    obs, _, _, _, info = env.step(np.array([1.0], np.float32))
    after = env.unwrapped.state.copy()
    assert not np.allclose(before, after)
    # render the post-step state from scratch: it must equal the observation
    probe = make_env("pendulum")
    probe.reset(seed=0)
    probe.unwrapped.state = after
    probe.unwrapped.last_u = env.unwrapped.last_u
    expected = to_observation(probe.unwrapped.render())
    np.testing.assert_allclose(obs, expected, atol=1e-6)
    np.testing.assert_array_equal(info["state"], after)


def test_action_scaling_reaches_the_env_bounds():
    env = make_env("pendulum")
    env.reset(seed=0)
    np.testing.assert_allclose(env.scale_action(np.array([-1.0])), [-2.0])
    np.testing.assert_allclose(env.scale_action(np.array([1.0])), [2.0])
    np.testing.assert_allclose(env.scale_action(np.array([0.25])), [0.5])
    np.testing.assert_allclose(env.scale_action(np.array([7.0])), [2.0])  # clipped
    env.step(np.array([0.5], np.float32))
    assert env.unwrapped.last_u == pytest.approx(1.0)
    np.testing.assert_allclose(env.normalize_action(np.array([1.0])), [0.5])
    assert env.action_space.low[0] == -1.0 and env.action_space.high[0] == 1.0


def test_mountaincar_crop_resize_and_the_car_is_visible():
    env = make_env("mountaincar")
    obs, _ = env.reset(seed=0)
    frame = env.last_frame
    assert frame.shape == (400, 600, 3)
    np.testing.assert_allclose(obs, to_observation(frame[:, 80:-80]), atol=1e-6)

    def car_column(position: float) -> float:
        env.unwrapped.state = np.array([position, 0.0])
        image = to_observation(env.unwrapped.render()[:, 80:-80])
        dark = np.argwhere(image < 0.3)  # the car body is the only dark blob
        assert len(dark) >= 12, "the car should cover a dozen or more dark pixels at 64x64"
        return dark[:, 1].mean()

    columns = [car_column(p) for p in (-0.9, -0.5, -0.1, 0.3)]
    assert all(b > a + 4 for a, b in zip(columns, columns[1:]))  # the car moves right on screen


def test_any_gymnasium_id_with_rgb_array_and_box_actions():
    for name in ("MountainCarContinuous-v0", "studio.envs.tasks:studio/SwingUpPendulum-v0"):
        env = make_env(name)
        obs, info = env.reset(seed=0)
        assert obs.shape == (64, 64) and "state" in info


@pytest.mark.parametrize(
    "name, message",
    [
        ("NoSuchEnv-v0", "unknown env"),
        ("nosuchmodule:Thing-v0", "unknown env"),
        ("CartPole-v1", "Discrete action space"),
    ],
)
def test_bad_env_ids_say_what_is_wrong(name, message):
    with pytest.raises(StudioError, match=message):
        make_env(name)


def test_an_env_without_rgb_array_is_refused():
    import gymnasium as gym

    class NoPixels(gym.Env):
        metadata = {"render_modes": ["human"]}
        action_space = gym.spaces.Box(-1, 1, (1,))
        observation_space = gym.spaces.Box(-1, 1, (1,))

    gym.register("studio_test/NoPixels-v0", entry_point=NoPixels, max_episode_steps=10)
    with pytest.raises(StudioError, match="rgb_array"):
        make_env("studio_test/NoPixels-v0")


def test_an_env_without_a_time_limit_needs_episode_steps():
    import gymnasium as gym

    gym.register("studio_test/Endless-v0", entry_point="studio.envs.tasks:SwingUpPendulum")
    with pytest.raises(StudioError, match="--episode-steps"):
        make_env("studio_test/Endless-v0")
    env = make_env("studio_test/Endless-v0", episode_steps=5)
    env.reset(seed=0)
    assert [env.step(np.zeros(1, np.float32))[3] for _ in range(5)][-1]  # truncated at 5


def test_carracing_hides_the_bottom_half_of_every_frame():
    env = make_env("carracing")
    obs, info = env.reset(seed=0)
    assert env.unwrapped.t >= 1.0  # the first frame is already at the driving zoom
    observations = [obs]
    for _ in range(6):
        obs, _, _, _, info = env.step(np.array([0.3, 1.0, -1.0], np.float32))
        observations.append(obs)
    for obs in observations:
        assert obs.shape == (64, 64)
        np.testing.assert_allclose(obs[32:], 127 / 255, atol=1e-6)  # rows 48: of 96
        assert obs[:32].std() > 0.02  # track and grass stay visible
    frame = env.last_frame  # the teacher's view: full colour, not occluded, the post-step frame
    assert frame.shape == (96, 96, 3) and frame is env.unwrapped.state
    car_red = (frame[48:, :, 0] > 150) & (frame[48:, :, 1] < 60)
    assert car_red.sum() >= 10
    occluded = frame.copy()
    occluded[48:] = 127
    np.testing.assert_allclose(obs, to_observation(occluded), atol=1e-6)
    hull = env.unwrapped.car.hull
    assert info["state"].shape == (8,)
    np.testing.assert_allclose(info["state"][:3], [hull.position[0], hull.position[1], hull.angle])


def test_carracing_actions_reach_the_car_scaled():
    env = make_env("carracing", episode_steps=3)
    env.reset(seed=0)
    np.testing.assert_allclose(env.scale_action(np.array([0.0, -1.0, -1.0])), [0.0, 0.0, 0.0])
    np.testing.assert_allclose(env.scale_action(np.array([-1.0, 1.0, 0.0])), [-1.0, 1.0, 0.5])
    car = env.unwrapped.car
    env.step(np.array([0.5, -1.0, -1.0], np.float32))  # normalised -1 gas and brake: none
    assert [w.gas for w in car.wheels] == [0.0] * 4 and [w.brake for w in car.wheels] == [0.0] * 4
    assert car.wheels[0].steer == pytest.approx(-0.5)  # CarRacing steers the wheels by -steer
    _, _, _, truncated, _ = env.step(np.array([0.0, 1.0, 0.0], np.float32))
    assert car.wheels[2].gas == pytest.approx(0.1)  # full gas, which CarRacing ramps up by 0.1 a step
    assert car.wheels[0].brake == pytest.approx(0.5) and not truncated
    assert env.step(np.zeros(3, np.float32))[3]  # episode_steps=3 ends the episode


@pytest.mark.parametrize("name", ["pendulum", "mountaincar", "carracing"])
def test_gymnasiums_own_checker_passes_and_the_spec_rebuilds_the_env(name):
    import warnings

    import gymnasium as gym
    from gymnasium.utils.env_checker import check_env

    env = make_env(name)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # it warns that a wrapper is applied: that is the point here
        check_env(env)
    again = gym.make(env.spec)  # the spec names the image wrapper with its arguments
    assert isinstance(again, type(env)) and again.observation_space == env.observation_space
    first, _ = env.reset(seed=3)
    second, _ = again.reset(seed=3)
    np.testing.assert_array_equal(first, second)
    env.close()
    again.close()
