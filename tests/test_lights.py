"""light_space_uvz and the scene's shadow map against independent geometry."""

import math

import torch

from torch_hdao import lights, pcf, scenes


def _world_points(scene):
    """World position of every pixel from the scene's own rays (not kornia's unprojection)."""
    k, pose = scene.intrinsics[0].double(), scene.cam_to_world[0].double()
    h, w = scene.depth.shape[-2:]
    ys, xs = torch.meshgrid(torch.arange(h, dtype=torch.float64), torch.arange(w, dtype=torch.float64), indexing="ij")
    d_cam = torch.stack([(xs - k[0, 2]) / k[0, 0], (ys - k[1, 2]) / k[1, 1], torch.ones_like(xs)], -1)
    z = scene.camera_z[0, 0].double()
    return pose[:3, 3] + (d_cam * z[..., None]) @ pose[:3, :3].T


def test_uvz_matches_hand_projection():
    s = scenes.render(30, 40, seed=2, dtype=torch.float64)
    for lvp in (lights.directional_light((0.3, -0.5, 0.8), (0.0, 6.0, 0.0), 9.0),
                lights.spot_light((4.0, 2.0, 6.0), (0.0, 6.0, 0.0), 70.0, 0.5, 50.0)):
        uvz = lights.light_space_uvz(s.camera_z, s.intrinsics, s.cam_to_world, lvp)[0]
        pts = _world_points(s)
        clip = torch.cat([pts, torch.ones_like(pts[..., :1])], -1) @ lvp.T
        ndc = clip[..., :3] / clip[..., 3:]
        want = torch.stack([(ndc[..., 0] + 1) / 2, (1 - ndc[..., 1]) / 2, ndc[..., 2]])
        front = clip[..., 3] > 0  # points behind a spot light have no projection: NaN
        assert torch.isnan(uvz[:, ~front]).all()
        torch.testing.assert_close(uvz[:, front], want[:, front], rtol=1e-9, atol=1e-9)


def test_directional_light_frame():
    """Straight down onto the ground: u grows with world x, v with -y, z with depth below the light."""
    lvp = lights.directional_light((0.0, 0.0, 1.0), (0.0, 0.0, 0.0), 2.0)
    pts = torch.tensor([[0.0, 0.0, 0.0, 1.0], [1.0, 0.0, 0.0, 1.0], [0.0, 1.0, 0.0, 1.0], [0.0, 0.0, 1.0, 1.0]],
                       dtype=torch.float64)
    ndc = pts @ lvp.T
    ndc = ndc[:, :3] / ndc[:, 3:]
    assert torch.allclose(ndc[0], torch.tensor([0.0, 0.0, 0.5], dtype=torch.float64))
    assert abs(abs(ndc[1, 0] - ndc[0, 0]) - 0.5) < 1e-12 or abs(abs(ndc[1, 1] - ndc[0, 1]) - 0.5) < 1e-12
    assert ndc[3, 2] < ndc[0, 2]  # higher point: nearer the light


def test_scene_shadows_agree_with_shadow_rays():
    """Hard PCF (2x2) of the ray-cast shadow map against shadow rays cast from every pixel's world
    point towards the light: they agree except within a texel or two of shadow edges."""
    s = scenes.render(96, 128, seed=0, dtype=torch.float64)
    direction = torch.tensor([-0.62, -0.45, 0.64], dtype=torch.float64)
    lvp = scenes.default_light_view_proj(tuple(direction.tolist()))
    sm = scenes.render_shadow_map(s, lvp, size=1024, dtype=torch.float64)
    uvz = lights.light_space_uvz(s.camera_z, s.intrinsics, s.cam_to_world, lvp)
    vis = pcf(sm, uvz, size=2, depth_bias=1e-3, receiver_plane_bias=True)[0, 0]
    pts = _world_points(s)
    to_light = (direction / direction.norm()).expand_as(pts)
    normal_offset = 1e-4 * to_light  # step off the surface so the ray does not hit its own origin
    t, _, _ = scenes.cast_rays(pts + normal_offset, to_light, s.primitives[0], ground=True)
    lit = ~torch.isfinite(t)
    inside = ((uvz[0] >= 0) & (uvz[0] <= 1)).all(0) & s.hit[0, 0]
    ray_vis = lit.double()
    agree = ((vis - ray_vis).abs() < 0.5) | ~inside
    assert (ray_vis[inside] == 0).float().mean() > 0.01, "the view must contain shadow"
    assert agree.double().mean() > 0.98, f"{1 - agree.double().mean():.2%} of pixels disagree"


def test_behind_spot_light_is_nan_and_lit():
    s = scenes.render(20, 20, seed=1, dtype=torch.float64)
    lvp = lights.spot_light((0.0, 3.0, 1.0), (0.0, 10.0, 0.0), 60.0, 0.1, 100.0)
    uvz = lights.light_space_uvz(s.camera_z, s.intrinsics, s.cam_to_world, lvp)
    assert torch.isnan(uvz).any()  # the camera sees points behind the light
    vis = pcf(torch.rand(1, 1, 8, 8, dtype=torch.float64), uvz, size=2)
    assert torch.equal(vis[torch.isnan(uvz[:, 2:])], torch.ones_like(vis[torch.isnan(uvz[:, 2:])]))
    assert not math.isnan(float(vis.sum()))
