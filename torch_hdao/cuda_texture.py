"""Bindless CUDA texture objects over a float32 tensor's rows, for ``pcf_fused``'s gathers.

A texture object describes memory that already exists (a pitch-linear 2D resource: a base
address, a row pitch, a width and a height); it copies nothing and owns nothing. ``pcf_fused``
reads a shadow map through one with ``tld4`` (a hardware Gather: the 2 x 2 texels of a bilinear
footprint in one instruction, TRITON_NOTES.md v19) instead of one load a texel.

The texels are read as unsigned 32-bit integers (``CU_AD_FORMAT_UNSIGNED_INT32``) and bitcast back
to float32 in the kernel, so that the texture unit passes every bit pattern through as it is:
NaN, infinities, signed zeros and subnormals alike. Made through the CUDA driver API with
``ctypes`` (torch exposes no texture objects); where the driver, the tensor's layout or the
device's limits do not allow one, :func:`texture_handle` returns None and the caller reads the
texels with loads.
"""

from __future__ import annotations

import ctypes
import functools
from collections import OrderedDict

import torch

__all__ = ["texture_handle"]

# cuda.h (CUDA 12/13 driver API), the values and layouts used here.
_CU_RESOURCE_TYPE_PITCH2D = 0x03
_CU_AD_FORMAT_UNSIGNED_INT32 = 0x03
_CU_TR_ADDRESS_MODE_CLAMP = 1
_CU_TR_FILTER_MODE_POINT = 0
_CU_TRSF_READ_AS_INTEGER = 0x01
_CU_DEVICE_ATTRIBUTE_TEXTURE_ALIGNMENT = 14
_CU_DEVICE_ATTRIBUTE_TEXTURE_PITCH_ALIGNMENT = 51
_CU_DEVICE_ATTRIBUTE_MAXIMUM_TEXTURE2D_LINEAR_WIDTH = 70
_CU_DEVICE_ATTRIBUTE_MAXIMUM_TEXTURE2D_LINEAR_HEIGHT = 71
_CU_DEVICE_ATTRIBUTE_MAXIMUM_TEXTURE2D_LINEAR_PITCH = 72


class _Pitch2D(ctypes.Structure):
    _fields_ = [("devPtr", ctypes.c_uint64), ("format", ctypes.c_int), ("numChannels", ctypes.c_uint),
                ("width", ctypes.c_size_t), ("height", ctypes.c_size_t), ("pitchInBytes", ctypes.c_size_t)]


class _ResourceUnion(ctypes.Union):
    _fields_ = [("pitch2D", _Pitch2D), ("reserved", ctypes.c_int * 32)]


class _ResourceDesc(ctypes.Structure):  # CUDA_RESOURCE_DESC: 144 bytes
    _fields_ = [("resType", ctypes.c_int), ("res", _ResourceUnion), ("flags", ctypes.c_uint)]


class _TextureDesc(ctypes.Structure):  # CUDA_TEXTURE_DESC: 104 bytes
    _fields_ = [("addressMode", ctypes.c_int * 3), ("filterMode", ctypes.c_int), ("flags", ctypes.c_uint),
                ("maxAnisotropy", ctypes.c_uint), ("mipmapFilterMode", ctypes.c_int),
                ("mipmapLevelBias", ctypes.c_float), ("minMipmapLevelClamp", ctypes.c_float),
                ("maxMipmapLevelClamp", ctypes.c_float), ("borderColor", ctypes.c_float * 4),
                ("reserved", ctypes.c_int * 12)]


@functools.lru_cache(maxsize=1)
def _driver():
    """libcuda with the four entry points used here typed, or None where it does not load."""
    try:
        lib = ctypes.CDLL("libcuda.so.1")
    except OSError:
        return None
    lib.cuTexObjectCreate.argtypes = [ctypes.POINTER(ctypes.c_uint64), ctypes.POINTER(_ResourceDesc),
                                      ctypes.POINTER(_TextureDesc), ctypes.c_void_p]
    lib.cuTexObjectDestroy.argtypes = [ctypes.c_uint64]
    lib.cuDeviceGet.argtypes = [ctypes.POINTER(ctypes.c_int), ctypes.c_int]
    lib.cuDeviceGetAttribute.argtypes = [ctypes.POINTER(ctypes.c_int), ctypes.c_int, ctypes.c_int]
    lib.cuCtxGetCurrent.argtypes = [ctypes.POINTER(ctypes.c_void_p)]
    lib.cuCtxSetCurrent.argtypes = [ctypes.c_void_p]
    lib.cuDevicePrimaryCtxRetain.argtypes = [ctypes.POINTER(ctypes.c_void_p), ctypes.c_int]
    return lib


def _make_current(lib, index: int) -> bool:
    """Make device ``index``'s primary context (torch's and Triton's) current in this thread if no
    context is, as Triton's launcher does; whether one is current then."""
    context = ctypes.c_void_p()
    if lib.cuCtxGetCurrent(ctypes.byref(context)) != 0:
        return False
    if context.value:
        return True
    device = ctypes.c_int()
    return (lib.cuDeviceGet(ctypes.byref(device), index) == 0
            and lib.cuDevicePrimaryCtxRetain(ctypes.byref(context), device) == 0
            and lib.cuCtxSetCurrent(context) == 0)


@functools.lru_cache(maxsize=16)
def _limits(index: int) -> tuple[int, ...] | None:
    """(base alignment, pitch alignment, largest width, height and pitch) of a pitch-linear 2D
    texture on CUDA device ``index``, or None where the driver does not say."""
    lib = _driver()
    if lib is None:
        return None
    device = ctypes.c_int()
    if lib.cuDeviceGet(ctypes.byref(device), index) != 0:
        return None
    values = []
    for attribute in (_CU_DEVICE_ATTRIBUTE_TEXTURE_ALIGNMENT, _CU_DEVICE_ATTRIBUTE_TEXTURE_PITCH_ALIGNMENT,
                      _CU_DEVICE_ATTRIBUTE_MAXIMUM_TEXTURE2D_LINEAR_WIDTH,
                      _CU_DEVICE_ATTRIBUTE_MAXIMUM_TEXTURE2D_LINEAR_HEIGHT,
                      _CU_DEVICE_ATTRIBUTE_MAXIMUM_TEXTURE2D_LINEAR_PITCH):
        value = ctypes.c_int()
        if lib.cuDeviceGetAttribute(ctypes.byref(value), attribute, device) != 0:
            return None
        values.append(value.value)
    return tuple(values)


# Texture objects by what they describe (device, address, width, height, pitch), with the int64
# device tensor holding each handle (the kernel loads it: a launch's integer arguments are fixed
# when the launch is prepared). At most _KEEP; the oldest is destroyed first. An object outlives
# the tensor it was made for harmlessly: it is used only for a live tensor with the same address
# and layout, whose memory it then describes exactly.
_KEEP = 32
_OBJECTS: OrderedDict[tuple, tuple[int, torch.Tensor]] = OrderedDict()


def texture_handle(rows: torch.Tensor, height: int) -> torch.Tensor | None:
    """A texture object over ``height`` rows of ``rows`` ((..., Ws) float32 CUDA, unit column
    stride, each row ``rows.stride(-2)`` elements after the last), texels read as their bits, clamp
    to edge, unnormalised coordinates; returned as a one-element int64 tensor on the device, or
    None where one cannot be made (no driver, an unaligned base or pitch, beyond the device's
    limits). Made once per address and layout."""
    if rows.device.type != "cuda" or rows.dtype != torch.float32 or rows.stride(-1) != 1:
        return None
    index = rows.device.index if rows.device.index is not None else torch.cuda.current_device()
    width, pitch, address = rows.shape[-1], rows.stride(-2) * 4, rows.data_ptr()
    key = (index, address, width, height, pitch)
    found = _OBJECTS.get(key)
    if found is not None:
        _OBJECTS.move_to_end(key)
        return found[1]
    limits = _limits(index)
    if limits is None:
        return None
    base_align, pitch_align, max_width, max_height, max_pitch = limits
    if (address % base_align or pitch % pitch_align or not 0 < width <= max_width or not 0 < height <= max_height
            or pitch > max_pitch):
        return None
    resource = _ResourceDesc()
    resource.resType = _CU_RESOURCE_TYPE_PITCH2D
    resource.res.pitch2D = _Pitch2D(address, _CU_AD_FORMAT_UNSIGNED_INT32, 1, width, height, pitch)
    texture = _TextureDesc()
    texture.addressMode[0] = texture.addressMode[1] = texture.addressMode[2] = _CU_TR_ADDRESS_MODE_CLAMP
    texture.filterMode = _CU_TR_FILTER_MODE_POINT
    texture.flags = _CU_TRSF_READ_AS_INTEGER
    handle, lib = ctypes.c_uint64(), _driver()
    # The driver makes the object in the current context, which must be the device's primary one.
    with torch.cuda.device(index):
        if not _make_current(lib, index):
            return None
        if lib.cuTexObjectCreate(ctypes.byref(handle), ctypes.byref(resource), ctypes.byref(texture), None):
            return None
        buffer = torch.tensor([handle.value], dtype=torch.int64, device=rows.device)
        if len(_OBJECTS) >= _KEEP:
            # Kernels launched with the oldest may still be running: let them finish first.
            _, (old, _) = _OBJECTS.popitem(last=False)
            torch.cuda.synchronize()
            lib.cuTexObjectDestroy(old)
    _OBJECTS[key] = (handle.value, buffer)
    return buffer
