"""Shared by the env tests: play one episode's first steps from a seed, keeping every observation."""


def rollout(env, seed, actions, options=None):
    obs, _ = env.reset(seed=seed, options=options)
    frames = [obs]
    for a in actions:
        obs, *_ = env.step(a)
        frames.append(obs)
    return frames
