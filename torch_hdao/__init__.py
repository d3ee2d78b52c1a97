"""torch_hdao: screen-space ambient occlusion (AMD HDAO) and high-quality PCF shadow filtering.

Batched PyTorch operators, each a functional form and a thin ``nn.Module``:

>>> import torch_hdao
>>> scene = torch_hdao.scenes.render(96, 128)
>>> ao = torch_hdao.hdao(scene.depth, normals=scene.normals, near=scene.near, far=scene.far)
"""

from . import lights, scenes
from .depth import camera_z
from .hdao import HDAO, HDAOStats, hdao
from .pcf import PCF, PCFStats, pcf

__all__ = ["camera_z", "hdao", "HDAO", "HDAOStats", "pcf", "PCF", "PCFStats", "lights", "scenes"]
__version__ = "0.1.0"
