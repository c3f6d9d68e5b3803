"""Models: output shapes and conventions for every encoder, relative-position behaviour, FLOPs
against a hand count, and a few-step training smoke run (with resume) that lowers the loss."""
import numpy as np
import pytest
import torch

from rbm_addon.body import load_body
from rbm_addon.layout import preset
from rbm_addon.tracks import SmplMotion
from training import train
from training.dataset import Augment, MotionItem, WindowSampler, build_cache
from training.models import RbmRegressor, count_flops


@pytest.mark.parametrize("encoder", ["transformer", "gru", "lstm", "rnn"])
@pytest.mark.parametrize("pose_repr", ["aa", "6d"])
def test_shapes_and_dynamic_time(encoder, pose_repr):
    torch.manual_seed(0)
    m = RbmRegressor(87, encoder=encoder, dim=32, heads=4, ff_dim=64, pose_repr=pose_repr).eval()
    with torch.no_grad():
        for t in (1, 7, 130):
            betas, pose, trans = m(torch.randn(2, t, 87))
            assert betas.shape == (2, t, 10) and pose.shape == (2, t, 24, 3) and trans.shape == (2, t, 3)
            raw = m.forward_raw(torch.randn(2, t, 87))[1]
            assert raw.shape == (2, t, 24, 3 if pose_repr == "aa" else 6)
    if pose_repr == "6d":
        assert float(pose.norm(dim=-1).max()) <= np.pi + 1e-5  # axis-angle with angle in [0, π]


def test_translation_is_an_offset_from_the_centroid():
    m = RbmRegressor(87, dim=32, ff_dim=64).eval()
    torch.nn.init.zeros_(m.trans_head.weight)
    torch.nn.init.zeros_(m.trans_head.bias)
    x = torch.randn(1, 5, 87)
    torch.testing.assert_close(m(x)[2], x[..., :3])


def test_relative_bias_is_translation_invariant_and_clipped():
    m = RbmRegressor(87, dim=32, ff_dim=64, max_distance=3).eval()
    attn = m.encoder.layers[0].attn
    with torch.no_grad():
        attn.rel_bias.copy_(torch.arange(7 * 4, dtype=torch.float32).reshape(7, 4))
    bias = attn.relative_bias(6, "cpu").detach()  # [H,T,T], offset j-i clipped to [-3, 3]
    assert bias.shape == (4, 6, 6)
    assert float(bias[1, 0, 1]) == float(bias[1, 3, 4]) == 4 * (1 + 3) + 1
    assert float(bias[2, 0, 5]) == float(bias[2, 0, 4]) == 4 * 6 + 2
    assert float(bias[0, 5, 0]) == 0.0


def test_flops_hand_count():
    m = RbmRegressor(87, dim=16, layers=1, heads=2, ff_dim=32)
    per_frame = 2 * (87 * 16 + 16 * 48 + 16 * 16 + 16 * 32 + 32 * 16 + 16 * 16 + 16 * 10 + 16 * 72 + 16 * 3)
    assert count_flops(m, 10) == 10 * per_frame + 2 * 2 * 10 * 10 * 16
    gru = RbmRegressor(87, encoder="gru", dim=16, layers=1)
    rec = 2 * 2 * 3 * 8 * (16 + 8)  # 2 directions, 3 gates, hidden 8
    heads = 2 * (87 * 16 + 16 * 16 + 16 * 10 + 16 * 72 + 16 * 3)
    assert count_flops(gru, 10) == 10 * (rec + heads)


def toy_motion(frames, rng):
    t = np.arange(frames)[:, None, None] / 60.0
    poses = 0.4 * np.sin(2 * np.pi * rng.uniform(0.3, 1.0, (1, 24, 3)) * t + rng.uniform(0, 6, (1, 24, 3)))
    trans = np.concatenate([0.3 * np.sin(t[:, 0]), 0.9 + 0.02 * np.cos(t[:, 0]), 0.5 * t[:, 0]], axis=1)
    return SmplMotion(np.zeros(10), poses, trans, 60.0)


def test_training_smoke_lowers_loss_and_resumes(tmp_path):
    rng = np.random.default_rng(0)
    items = [MotionItem(f"toy{i}", "p", toy_motion(200, rng)) for i in range(2)]
    layout, aug = preset("rbm-all"), Augment(copies=2)
    folder = build_cache(items, load_body("open"), layout, aug, 0, str(tmp_path / "cache"),
                         progress=lambda m: None)
    sampler = WindowSampler(folder, layout, aug)
    config = {"name": "smoke", "run_dir": str(tmp_path / "run"), "seed": 1, "val_every": 1000,
              "val_stride": 40, "log_every": 1000,
              "model": {"dim": 32, "heads": 4, "ff_dim": 64, "dropout": 0.0},
              "loss": {"pose": "geodesic", "w_beta": 0.1, "w_trans": 1.0},
              "optim": {"lr": 3e-3, "batch_size": 8}}
    first = train.run(config, max_steps=2, threads=1, data=(sampler, sampler))
    again = train.run(config, resume=True, max_steps=60, threads=1, data=(sampler, sampler))
    assert again["step"] == 60
    assert again["history"][-1]["total"] < 0.7 * first["history"][-1]["total"]
