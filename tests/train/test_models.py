"""The MAE masks exactly its ratio and learns; agents build for every method and act on batches."""

import numpy as np
import pytest
import torch

from m3l_eval.models import METHODS, MAEConfig, ModelSpec, MultimodalMAE, get_method

TINY = dict(action_dim=3, n_tactile=2, frame_stack=2, dim=32, depth=1, heads=2, mlp_dim=64, decoder_dim=32,
            decoder_depth=1, decoder_heads=2, decoder_mlp_dim=64, stem_widths=(8, 16, 16), mask_ratio=0.95,
            tactile_weight=10.0, state_size=23, grid=4)


def _obs(batch=4, frames=2, sensors=2, seed=0):
    g = torch.Generator().manual_seed(seed)
    return {"image": torch.rand(batch, frames, 64, 64, 3, generator=g),
            "tactile": torch.randn(batch, frames, 3 * sensors, 32, 32, generator=g),
            "state": torch.randn(batch, frames, 23, generator=g)}


@pytest.mark.parametrize("grid, use_image, n_tactile, expected_visible", [
    (8, True, 2, 10),  # the paper's: 192 tokens, 182 masked (60 image + 61 + 61), 4 + 3 + 3 visible
    (8, True, 1, 7),  # the hand: 128 tokens, 121 masked
    (8, True, 0, 4),
    (4, True, 2, 3),
])
def test_masking_keeps_exactly_the_configured_ratio(grid, use_image, n_tactile, expected_visible):
    cfg = MAEConfig(use_image=use_image, n_tactile=n_tactile, frame_stack=2, dim=32, depth=1, heads=2, mlp_dim=64,
                    decoder_dim=32, decoder_depth=1, decoder_heads=2, decoder_mlp_dim=64, stem_widths=(8, 16, 16),
                    grid=grid)
    mae = MultimodalMAE(cfg)
    tokens = grid * grid * (int(use_image) + n_tactile)
    assert sum(mae.masked_counts()) == int(0.95 * tokens)
    _, info = mae(_obs(sensors=max(n_tactile, 1)))
    assert info["visible"] == tokens - sum(mae.masked_counts()) == expected_visible
    recon = mae.reconstruct(_obs(sensors=max(n_tactile, 1)))
    per_modality_visible = [int(v["visible"][0].sum()) for v in recon.values()]
    assert per_modality_visible == [grid * grid - m for m in mae.masked_counts()]


def test_mae_loss_falls_on_a_fixed_batch():
    torch.manual_seed(0)
    mae = MultimodalMAE(MAEConfig(frame_stack=2, dim=32, depth=1, heads=2, mlp_dim=64, decoder_dim=32,
                                  decoder_depth=1, decoder_heads=2, decoder_mlp_dim=64, stem_widths=(8, 16, 16), grid=4))
    obs = _obs(batch=8)
    optimizer = torch.optim.Adam(mae.parameters(), lr=3e-3)
    losses = []
    for _ in range(60):
        loss, _ = mae(obs)
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
        losses.append(loss.item())
    assert np.mean(losses[-5:]) < 0.5 * np.mean(losses[:5])


@pytest.mark.parametrize("method", [m for m in METHODS if m != "frozen"])  # frozen: its own test
def test_every_method_builds_and_acts_on_a_batch(method):
    agent = get_method(method).build(ModelSpec(method=method, **TINY))
    obs = {k: v for k, v in _obs().items() if k in METHODS[method].obs_keys}
    action, logprob, entropy, value = agent.get_action_and_value(obs)
    assert action.shape == (4, 3) and logprob.shape == (4,) and value.shape == (4, 1)
    logprob2, _, _, aux, _ = agent.evaluate_actions(obs, action)
    assert torch.allclose(logprob, logprob2, atol=1e-5)
    assert (float(aux) > 0) == METHODS[method].mae_loss
    assert agent.act_mean(obs).abs().max() < 0.1  # the small initial policy head


def test_a_presets_model_sizes_reach_the_built_mae():
    """The MAE's sizes are declared once (MAEArchitecture): a preset's values, with one changed by
    `--set`, reach the checkpoint's ModelSpec and the module that is built from it."""
    from dataclasses import fields, replace

    from m3l_eval.models.mae import MAEArchitecture
    from m3l_eval.train.ppo import model_spec
    from m3l_eval.train.presets import PRESETS

    cfg = replace(PRESETS["cpu"], dim=32, heads=4, grid=8, tactile_weight=3.0, stem_widths=(8, 8, 16))
    spec = model_spec("m3l", cfg, action_dim=3, n_tactile=2, state_size=0)
    built = get_method("m3l").build(spec).extractor.mae.cfg
    assert spec.architecture() == built.architecture() == cfg.architecture()
    assert set(cfg.architecture()) == {f.name for f in fields(MAEArchitecture)}
    assert (built.dim, built.grid, built.tactile_weight, built.stem_widths) == (32, 8, 3.0, (8, 8, 16))


def test_flatten_readout_keeps_where_a_token_is_and_the_mean_does_not():
    """The mean over tokens (the paper's readout) cannot tell two grids apart whose tokens are the
    same but in other places; the flatten readout can, and sizes its features to the policy's tokens."""
    from m3l_eval.models.agent import read_out

    tokens = torch.randn(1, 48, 32)
    swapped = tokens[:, torch.randperm(48, generator=torch.Generator().manual_seed(0))]
    assert torch.allclose(read_out(tokens, "mean"), read_out(swapped, "mean"), atol=1e-6)
    assert not torch.allclose(read_out(tokens, "flatten"), read_out(swapped, "flatten"))
    for method, tokens_seen in (("m3l", 48), ("m3l-vision", 16), ("touch-mae", 32), ("e2e", 48)):
        agent = get_method(method).build(ModelSpec(method=method, readout="flatten", **TINY))
        obs = {k: v for k, v in _obs().items() if k in METHODS[method].obs_keys}
        assert agent.extractor.out_dim == tokens_seen * 32
        assert agent.extractor(obs).shape == (4, tokens_seen * 32), method
        _, _, _, aux, _ = agent.evaluate_actions(obs, agent.act_mean(obs))
        assert (float(aux) > 0) == METHODS[method].mae_loss  # the MAE loss still trains beside it


def test_without_ppo_training_the_encoder_only_the_reconstruction_reaches_it():
    """ppo_trains_encoder=False: the policy and value losses train the head, not the MAE's stem and
    encoder; the reconstruction loss still does. With the default both reach the encoder."""
    for ppo_trains_encoder in (True, False):
        torch.manual_seed(0)
        agent = get_method("m3l").build(ModelSpec(method="m3l", ppo_trains_encoder=ppo_trains_encoder, **TINY))
        obs = {k: v for k, v in _obs().items() if k in METHODS["m3l"].obs_keys}
        logprob, _, value, aux, _ = agent.evaluate_actions(obs, torch.rand(4, 3))
        encoder = [p for p in agent.extractor.mae.encoder.parameters()] + \
                  [p for p in agent.extractor.mae.image_stem.parameters()]
        rl = torch.autograd.grad((logprob.sum() + value.sum()), encoder + list(agent.extractor.head.parameters()),
                                 allow_unused=True, retain_graph=True)
        reaches = [g is not None and float(g.abs().sum()) > 0 for g in rl]
        assert all(reaches[len(encoder):]), "PPO trains the head layer either way"
        assert any(reaches[:len(encoder)]) == ppo_trains_encoder
        mae_grads = torch.autograd.grad(aux, encoder, allow_unused=True)
        assert any(g is not None and float(g.abs().sum()) > 0 for g in mae_grads)


def test_vision_policy_ignores_touch_and_m3l_does_not():
    torch.manual_seed(0)
    obs, touched = _obs(), _obs()
    touched["tactile"] = touched["tactile"] + 3.0
    for method, should_change in (("m3l-vision", False), ("m3l", True), ("e2e", True)):
        agent = get_method(method).build(ModelSpec(method=method, **TINY)).eval()
        with torch.no_grad():
            changed = not torch.allclose(agent.get_value(obs), agent.get_value(touched))
        assert changed == should_change, method


def test_frozen_method_loads_a_local_encoder_file_and_keeps_it_frozen(tmp_path):
    from dataclasses import replace as dc_replace

    from m3l_eval.models.frozen import FrozenEncoderError, ViT, ViTConfig, read_encoder_file, write_encoder_file

    cfg = ViTConfig(img_size=32, patch_size=8, embed_dim=32, depth=1, num_heads=2)
    torch.manual_seed(0)
    weights = {k: torch.randn_like(v) * 0.05 for k, v in ViT(cfg).state_dict().items()}
    path = tmp_path / "encoder.safetensors"
    write_encoder_file(path, cfg, weights)  # the test writes its own encoder: nothing is downloaded
    read_cfg, tensors = read_encoder_file(path)
    assert read_cfg == cfg
    spec = ModelSpec(method="frozen", **{**TINY, "encoder": cfg.to_dict()})
    agent = get_method("frozen").build(spec)
    agent.extractor.load_encoder(tensors)
    obs = {"image": _obs()["image"]}
    frozen_before = {k: v.clone() for k, v in agent.extractor.encoder.state_dict().items()}
    head_before = agent.extractor.proj[0].weight.clone()
    optimizer = torch.optim.Adam([p for p in agent.parameters() if p.requires_grad], lr=1e-2)
    _, logprob, _, value = agent.get_action_and_value(obs)
    (value.mean() + logprob.mean()).backward()
    optimizer.step()
    assert all(torch.equal(frozen_before[k], v) for k, v in agent.extractor.encoder.state_dict().items())
    assert not torch.equal(head_before, agent.extractor.proj[0].weight)
    assert torch.equal(agent.extractor.encoder.patch_embed.proj.weight, tensors["patch_embed.proj.weight"])
    junk = tmp_path / "junk.safetensors"
    from safetensors.torch import save_file

    save_file({"x": torch.zeros(1)}, str(junk))
    with pytest.raises(FrozenEncoderError, match="not a frozen encoder file"):
        read_encoder_file(junk)
    with pytest.raises(FrozenEncoderError, match="needs a pretrained encoder"):
        get_method("frozen").build(dc_replace(spec, encoder=None))


def test_stacked_frames_land_in_the_documented_channels_without_touching_the_input():
    from m3l_eval.models.tokens import image_channels_first, normalise_tactile, tactile_per_sensor

    image = torch.rand(2, 4, 64, 64, 3)
    stacked = image_channels_first(image)
    assert stacked.shape == (2, 12, 64, 64) and stacked.is_contiguous(memory_format=torch.channels_last)
    for f in range(4):
        for c in range(3):
            assert torch.equal(stacked[:, 3 * f + c], image[:, f, :, :, c])  # channel 3f + c: frame f, colour c
    for frames, sensors in [(4, 2), (1, 1)]:
        tactile = torch.randn(2, frames, 3 * sensors, 32, 32)
        before = tactile.clone()
        per_sensor = tactile_per_sensor(tactile, normalise=True)
        assert torch.equal(tactile, before)  # normalised on a copy, never in place on the observation
        assert len(per_sensor) == sensors
        for s, x in enumerate(per_sensor):
            for f in range(frames):
                assert torch.allclose(x[:, 3 * f:3 * f + 3], normalise_tactile(tactile[:, f, 3 * s:3 * s + 3]))


def test_feature_norm_uses_the_committed_statistics_and_learns_new_ones_only_when_observing():
    """Within `observe()` batches count toward the next statistics but are transformed by the
    committed ones (what PPO's ratio needs: the same function at collection and update time);
    `commit()` makes the observed mean and variance the transform; outside `observe()` nothing is counted."""
    from m3l_eval.models.feature_norm import FeatureNorm

    norm = FeatureNorm(3)
    x = torch.randn(500, 3, generator=torch.Generator().manual_seed(0)) * torch.tensor([0.01, 1.0, 5.0]) + 2.0
    assert norm.commit() is False  # nothing observed yet: stays the identity
    with norm.observe():
        for chunk in x.split(100):
            assert torch.allclose(norm(chunk), chunk.clamp(-10, 10))  # still the identity while observing
    norm(torch.full((7, 3), 1e3))  # outside observe(): an evaluation batch, not counted
    assert norm.commit() is True
    assert torch.allclose(norm.mean, x.mean(0), atol=1e-5)
    assert torch.allclose(norm.var, x.var(0, unbiased=False), rtol=1e-4)
    assert int(norm.count) == 500
    out = norm(x)
    assert torch.allclose(out.mean(0), torch.zeros(3), atol=1e-4)
    assert torch.allclose(out.std(0, unbiased=False), torch.ones(3), atol=1e-3)
    assert norm.commit() is False  # the pending statistics were used up
    assert float(norm(torch.full((1, 3), 1e3)).max()) == 10.0  # far outside the rollout: clipped, finite


@pytest.mark.parametrize("method", ["m3l", "e2e"])
def test_feature_norm_shows_the_heads_how_their_features_vary(method):
    """An untrained agent's features hardly vary from one observation to the next (the sin-cos
    positions and modality embeddings dominate its tokens); standardised, they vary at unit scale,
    and the action and value differ between observations far more than without it."""
    torch.manual_seed(0)
    plain = get_method(method).build(ModelSpec(method=method, **TINY))
    torch.manual_seed(0)
    normed = get_method(method).build(ModelSpec(method=method, feature_norm=True, **TINY))
    obs = {k: v for k, v in _obs(batch=64).items() if k in METHODS[method].obs_keys}
    with torch.no_grad():
        raw = normed.extractor(obs)
        assert torch.equal(raw, plain.extractor(obs))  # the same network underneath
        with normed.feature_norm.observe():
            normed.get_action_and_value(obs)
        normed.feature_norm.commit()
        seen = normed.features(obs)
        assert raw.std(0).mean() < 0.01 * raw.abs().mean()  # measured: 0.0015 at a magnitude of 0.63
        assert torch.allclose(seen.std(0, unbiased=False).mean(), torch.tensor(1.0), atol=0.02)
        spread = {name: agent.critic(agent.features(obs)).std() for name, agent in (("plain", plain), ("normed", normed))}
    assert spread["normed"] > 50 * spread["plain"], spread  # measured: 0.60 vs 0.0011


@pytest.mark.parametrize("method", ["m3l", "e2e"])
def test_stem_norm_lets_an_untrained_encoder_see_its_input(method):
    """Layer-normalised stem tokens have the scale of the positions they are added to, so the pooled
    features of an untrained agent vary over observations far more than with the raw stem (whose
    tokens are ~1 % of the embeddings); the option builds a model of its own, saved in its spec."""
    torch.manual_seed(0)
    plain = get_method(method).build(ModelSpec(method=method, **TINY))
    torch.manual_seed(0)
    normed = get_method(method).build(ModelSpec(method=method, stem_norm=True, **TINY))
    assert normed.extractor.mae.image_norm is not None and plain.extractor.mae.image_norm is None
    obs = {k: v for k, v in _obs(batch=64).items() if k in METHODS[method].obs_keys}
    with torch.no_grad():
        relative = {name: (f.std(0).mean() / f.abs().mean()).item()
                    for name, f in (("plain", plain.extractor(obs)), ("normed", normed.extractor(obs)))}
    # measured: 6.4x here (0.016 vs 0.0024); on 64 insertion resets at the cpu sizes 8x (0.011 vs 0.0013)
    assert relative["normed"] > 4 * relative["plain"], relative
