"""The small scenes both interpreter scripts run the Triton kernels on (tests/test_triton_interpret.py,
tests/test_reduced.py): the built-in scene with a little noise, with a flat top tile row (something
to skip), and with NaN and infinite holes."""

import torch

from torch_hdao import scenes


def interpret_cases():
    """(scene, generator, noisy, flat_top, holes, cases): the cases every script runs, the
    generator left where the noise took it."""
    s = scenes.render(40, 70, seed=2)
    g = torch.Generator().manual_seed(1)
    noisy = (s.depth + 1e-4 * torch.rand(s.depth.shape, generator=g)).clamp(0, 1)
    flat_top = noisy.clone()
    flat_top[..., :32, :] = 0.5  # a tile row with no valley, so skipping has something to skip
    holes = noisy.clone()
    holes[..., 5:12, 9:20] = float("nan")  # NaN next to valid texels: a NaN twin forms no valley
    holes[..., 20:26, 40:47] = float("inf")
    cases = [
        dict(depth=noisy, rings=1),
        dict(depth=holes, normals=s.normals, rings=4),
        dict(depth=flat_top, normals=s.normals, rings=4),
        dict(depth=noisy, rings=4, kernel_scale=(1.7, 0.6)),
        dict(depth=noisy, normals=s.normals, rings=2, use_normals=False),
        dict(depth=(1 - noisy).half(), rings=3, convention="reversed"),
    ]
    return s, g, noisy, flat_top, holes, cases
