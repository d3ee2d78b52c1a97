"""Kornia augmentations: kornia's conventions, and shadows where the analytic scene has them."""

import pickle

import kornia.augmentation as K
import pytest
import torch

from torch_hdao import scenes
from torch_hdao.augment import RandomAmbientOcclusion, RandomCastShadow, cast_shadow_visibility


@pytest.fixture(scope="module")
def scene():
    return scenes.render(60, 80, seed=0, batch=3)


def _ao(**kw):
    return RandomAmbientOcclusion(**{"p": 1.0, **kw})


def _cs(**kw):
    return RandomCastShadow(**{"p": 1.0, **kw})


def test_parameters_in_range():
    torch.manual_seed(0)
    aug = _ao(intensity=(1.0, 2.0), reject_radius=(0.3, 0.5), rings=(2, 3))
    for _ in range(20):
        p = aug.generate_parameters((6, 3, 8, 8))
        assert ((p["intensity"] >= 1) & (p["intensity"] <= 2)).all()
        assert ((p["reject_radius"] >= 0.3) & (p["reject_radius"] <= 0.5)).all()
        assert set(p["rings"].tolist()) <= {2, 3}
    cs = _cs(elevation=(20, 40), azimuth=(-30, 30), size=(3, 5), strength=(0.2, 0.6))
    for _ in range(20):
        p = cs.generate_parameters((6, 3, 8, 8))
        assert ((p["elevation"] >= 20) & (p["elevation"] <= 40)).all()
        assert ((p["azimuth"] >= -30) & (p["azimuth"] <= 30)).all()
        assert set(p["size"].tolist()) <= {3, 4, 5}
        assert ((p["strength"] >= 0.2) & (p["strength"] <= 0.6)).all()
        ld = p["light_direction"]
        torch.testing.assert_close(ld.norm(dim=1), torch.ones(6, dtype=ld.dtype))
        # elevation above the plane perpendicular to the camera's up axis (-y)
        torch.testing.assert_close(torch.rad2deg(torch.asin(-ld[:, 1])), p["elevation"])


@pytest.mark.parametrize("make", [_ao, _cs])
def test_p0_identity_p1_applies_and_input_untouched(scene, make):
    img, z, k = scene.albedo, scene.camera_z, scene.intrinsics
    before = img.clone(), z.clone()
    out0 = make(p=0.0)(img, depth=z, camera_matrix=k) if make is _cs else make(p=0.0)(img, depth=z)
    assert torch.equal(out0, img)
    aug = make()
    out1 = aug(img, depth=z, camera_matrix=k) if make is _cs else aug(img, depth=z)
    assert out1.shape == img.shape and out1.dtype == img.dtype
    assert bool(((out1 >= 0) & (out1 <= 1)).all()) and torch.isfinite(out1).all()
    for i in range(3):
        assert (out1[i] < img[i]).any(), "p=1 must darken every sample somewhere"
    assert torch.equal(img, before[0]) and torch.equal(z, before[1])


@pytest.mark.parametrize("make", [_ao, _cs])
def test_same_on_batch_and_replay(scene, make):
    img = scene.albedo[:1].expand(3, -1, -1, -1).contiguous()
    z = scene.camera_z[:1].expand(3, -1, -1, -1).contiguous()
    kw = {"camera_matrix": scene.intrinsics[:1].expand(3, 3, 3)} if make is _cs else {}
    aug = make(same_on_batch=True)
    out = aug(img, depth=z, **kw)
    assert torch.equal(out[0], out[1]) and torch.equal(out[1], out[2])
    for key, v in aug._params.items():
        if key not in ("batch_prob", "forward_input_shape"):
            assert (v == v[0]).all(), key
    aug2 = make()
    a = aug2(scene.albedo, depth=scene.camera_z, **({"camera_matrix": scene.intrinsics} if make is _cs else {}))
    b = aug2(scene.albedo, depth=scene.camera_z, params=aug2._params, **({"camera_matrix": scene.intrinsics} if make is _cs else {}))
    assert torch.equal(a, b)


def test_inside_augmentation_sequential_with_geometry(scene):
    torch.manual_seed(3)
    rgbd = torch.cat([scene.albedo, scene.camera_z], 1)
    seq = K.AugmentationSequential(K.RandomHorizontalFlip(p=1.0), _cs(camera_matrix=scene.intrinsics),
                                   K.RandomAffine(degrees=5.0, p=1.0), _ao())
    out = seq(rgbd)
    assert out.shape == rgbd.shape and torch.isfinite(out).all()
    # Depth passes through our augmentations: it is warped exactly like the image.
    flipped = torch.flip(rgbd, dims=[-1])
    again = K.AugmentationSequential(K.RandomHorizontalFlip(p=1.0), _ao())(rgbd)
    assert torch.equal(again[:, 3:], flipped[:, 3:])
    # The AO follows the flip: AO of the flipped depth, not a flipped AO of the original.
    aug = _ao(same_on_batch=True, intensity=(2.0, 2.0), reject_radius=(0.4, 0.4), rings=(4, 4))
    alone = aug(flipped[:, :3], depth=flipped[:, 3:])
    in_seq = K.AugmentationSequential(K.RandomHorizontalFlip(p=1.0), aug)(rgbd)[:, :3]
    torch.testing.assert_close(in_seq, alone)


def test_gradients_reach_the_image(scene):
    img = scene.albedo.clone().requires_grad_(True)
    out = _ao()(img, depth=scene.camera_z) + _cs()(img, depth=scene.camera_z, camera_matrix=scene.intrinsics)
    out.sum().backward()
    assert img.grad is not None and (img.grad != 0).any()


def test_float64_kept_and_bad_input(scene):
    out = _ao()(scene.albedo.double(), depth=scene.camera_z.double())
    assert out.dtype == torch.float64
    with pytest.raises(ValueError, match="depth"):
        _ao()(scene.albedo)
    with pytest.raises(ValueError, match="camera_matrix"):
        _cs()(scene.albedo, depth=scene.camera_z)
    with pytest.raises(ValueError, match="rings"):
        RandomAmbientOcclusion(rings=(0, 5))
    with pytest.raises(ValueError, match="depth_mode"):
        RandomAmbientOcclusion(depth_mode="disparity")


def test_ndc_depth_mode(scene):
    torch.manual_seed(1)
    a = _ao(same_on_batch=True)
    m = a(scene.albedo, depth=scene.camera_z)
    b = RandomAmbientOcclusion(p=1.0, depth_mode="ndc", near=scene.near, far=scene.far)
    out = b(scene.albedo, depth=scene.depth, params=a._params)
    torch.testing.assert_close(out, m, atol=2e-3, rtol=0)  # NDC -> camera Z in float32


def test_dataloader_with_workers(scene):
    class Data(torch.utils.data.Dataset):
        def __len__(self):
            return 4

        def __getitem__(self, i):
            return scene.albedo[i % 3], scene.camera_z[i % 3]

    aug = _ao()
    pickle.loads(pickle.dumps(aug))
    pickle.loads(pickle.dumps(_cs(camera_matrix=scene.intrinsics[0])))
    loader = torch.utils.data.DataLoader(Data(), batch_size=2, num_workers=2)
    for img, z in loader:
        out = aug(img, depth=z)
        assert out.shape == img.shape


def test_cast_shadow_matches_ray_cast_shadow():
    """The scene lit from a known direction: pixels the analytic scene puts in shadow (a ray to the
    light hits a primitive, or the surface faces away) against the augmentation's visibility."""
    s = scenes.render(240, 320, seed=0, dtype=torch.float64)  # enough points to resolve the boxes
    ld_cam = torch.nn.functional.normalize(torch.tensor([0.5, -0.6, 0.6], dtype=torch.float64), dim=0)
    vis = cast_shadow_visibility(s.camera_z.float(), s.intrinsics.float(), ld_cam[None].float(), size=4)[0, 0]
    pose = s.cam_to_world[0]
    ld_world = pose[:3, :3] @ ld_cam
    k = s.intrinsics[0]
    ys, xs = torch.meshgrid(torch.arange(240, dtype=torch.float64), torch.arange(320, dtype=torch.float64), indexing="ij")
    d_cam = torch.stack([(xs - k[0, 2]) / k[0, 0], (ys - k[1, 2]) / k[1, 1], torch.ones_like(xs)], -1)
    pts = pose[:3, 3] + (d_cam * s.camera_z[0, 0][..., None]) @ pose[:3, :3].T
    t, _, _ = scenes.cast_rays(pts + 1e-4 * ld_world, ld_world.expand_as(pts), s.primitives[0])
    n_hdao = s.normals[0].permute(1, 2, 0)
    n_world = torch.stack([n_hdao[..., 0], -n_hdao[..., 1], n_hdao[..., 2]], -1) @ pose[:3, :3].T
    lit = ~torch.isfinite(t) & ((n_world * ld_world).sum(-1) > 0)
    near = s.hit[0, 0] & (s.camera_z[0, 0] < 4 * s.camera_z[0, 0][s.hit[0, 0]].median())
    # Away from shadow edges (the PCF footprint and splatting blur them), they agree.
    lit_f = lit.double()[None, None]
    edge = torch.nn.functional.max_pool2d(lit_f, 7, 1, 3) != -torch.nn.functional.max_pool2d(-lit_f, 7, 1, 3)
    core = near & ~edge[0, 0]
    assert (~lit[core]).double().mean() > 0.05, "the view must contain shadow"
    agree = ((vis > 0.5) == lit)[core].double().mean()
    assert agree > 0.97, f"{1 - agree:.2%} of core pixels disagree"


def test_example_script_on_user_pairs(tmp_path):
    import subprocess
    import sys
    from pathlib import Path

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np
    from PIL import Image

    s = scenes.render(48, 64, seed=2)
    plt.imsave(tmp_path / "rgb.png", s.albedo[0].permute(1, 2, 0).numpy())
    z = s.camera_z[0, 0].clamp(max=60).numpy()
    Image.fromarray((z * 1000).astype(np.uint16)).save(tmp_path / "depth.png")
    np.save(tmp_path / "depth.npy", z)
    script = Path(__file__).resolve().parent.parent / "examples" / "augment_rgbd.py"
    fx = str(float(s.intrinsics[0, 0, 0]))
    for depth in ("depth.png", "depth.npy"):
        out = tmp_path / f"grid_{depth}.png"
        r = subprocess.run([sys.executable, str(script), "--image", str(tmp_path / "rgb.png"), "--depth",
                            str(tmp_path / depth), "--fx", fx, "--batches", "2", "--batch-size", "2", "--out", str(out)],
                           capture_output=True, text=True, timeout=300)
        assert r.returncode == 0, r.stderr
        grid = plt.imread(out)
        assert grid.shape[:2] == (2 * 48, 2 * 64)
