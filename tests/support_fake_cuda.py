"""A simulated CUDA device for tests on machines without one (no fixtures here; see tests/e2e/test_device_placement.py).

Under `FakeCuda()` (a TorchFunctionMode) a tensor is "on cuda:0" when its storage was made there: by a factory
given a CUDA device, by `.to(cuda)` / `.cuda()` (or Module.to, which moves parameters the same way), or as the
output of any op with such an input. Such tensors report `device == cuda:0` and `is_cuda`, and compute on the
CPU. Like a real GPU:

- an op mixing a cuda:0 tensor with a CPU tensor of one or more dimensions raises DeviceMixError (CPU scalars,
  0-dim, are allowed; so is `copy_` between the two, a transfer);
- `.numpy()` of a cuda:0 tensor raises TypeError;
- every device-to-host sync is counted in `syncs` (by name): `.item()`, `.tolist()`, `bool()`, `int()`,
  `float()`, `.cpu()` / `.to("cpu")` / `copy_` into a CPU tensor, and the ops whose output size depends on
  the data (nonzero, bincount, unique, masked_select, boolean indexing, repeat_interleave without output_size).

Gradients are made by autograd's C++ engine, outside the mode: `.grad` of a cuda:0 parameter is marked when it
is read, and ops inside `backward()` (custom autograd functions) may mix without an error.
`torch.cuda.is_available` / `device_count` must be patched to say True / 1 (see `fake_cuda_runtime`).
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

import torch
from torch.overrides import TorchFunctionMode
from torch.utils._pytree import tree_flatten

CUDA0 = torch.device("cuda", 0)
CPU = torch.device("cpu")

_DEVICE_GET = torch.Tensor.device.__get__
_IS_CUDA_GET = torch.Tensor.is_cuda.__get__
_GRAD_GET = torch.Tensor.grad.__get__
_DATA_SET = torch.Tensor.data.__set__
_SYNC_METHODS = {"item", "tolist", "__bool__", "__int__", "__float__", "__index__"}
_SIZE_FROM_DATA = {"nonzero", "argwhere", "bincount", "unique", "unique_consecutive", "masked_select"}
_TRANSFERS = {"to", "cuda", "cpu"}
_METADATA = {"_has_compatible_shallow_copy_type", "is_same_size", "is_set_to"}  # no data touched: no device rule


class DeviceMixError(AssertionError):
    """An op got tensors on cuda:0 and on the CPU, which a real GPU refuses."""


def _is_cuda(device: Any) -> bool:
    return device is not None and torch.device(device).type == "cuda"


def _name(func: Any) -> str:
    return str(getattr(func, "__name__", func))


class FakeCuda(TorchFunctionMode):
    """The simulated device (see the module docstring); `syncs` counts device-to-host syncs by name."""

    def __init__(self) -> None:
        super().__init__()
        self.storages: dict[int, Any] = {}  # StorageImpl address -> storage, kept alive so no address is reused
        self.syncs: Counter[str] = Counter()
        self.in_backward = 0

    # -- marking -----------------------------------------------------------------------------------------------
    def on_device(self, t: Any) -> bool:
        """True when tensor `t` lives on the simulated cuda:0."""
        if not isinstance(t, torch.Tensor) or t.is_meta:
            return False
        return t.untyped_storage()._cdata in self.storages

    def mark(self, value: Any) -> Any:
        """Put every tensor in `value` (nested) on the simulated device; returns `value`."""
        for t in tree_flatten(value)[0]:
            if isinstance(t, torch.Tensor) and not t.is_meta:
                storage = t.untyped_storage()
                self.storages[storage._cdata] = storage
        return value

    def total_syncs(self) -> int:
        """All device-to-host syncs so far."""
        return sum(self.syncs.values())

    # -- the mode ----------------------------------------------------------------------------------------------
    def __torch_function__(self, func: Any, types: Any, args: Any = (), kwargs: Any = None) -> Any:
        kwargs = dict(kwargs or {})
        if func == _DEVICE_GET:
            return CUDA0 if self.on_device(args[0]) else func(*args)
        if func == _IS_CUDA_GET:
            return self.on_device(args[0])
        if func == _GRAD_GET:
            grad = func(*args)
            return self.mark(grad) if grad is not None and self.on_device(args[0]) else grad
        name = _name(func)
        if func == _DATA_SET or name in _METADATA:
            return func(*args, **kwargs)
        if name == "backward" or func is torch.autograd.backward:
            self.in_backward += 1
            try:
                return func(*args, **kwargs)
            finally:
                self.in_backward -= 1
        if name in ("pin_memory",):
            return args[0]
        if name == "is_pinned":
            return False
        if name == "numpy" and self.on_device(args[0]):
            raise TypeError("can't convert cuda:0 device type tensor to numpy. Use Tensor.cpu() to copy it first.")
        if name in _TRANSFERS and isinstance(args[0], torch.Tensor):
            return self._transfer(func, name, args, kwargs)
        return self._op(func, name, args, kwargs)

    def _transfer(self, func: Any, name: str, args: Any, kwargs: dict[str, Any]) -> Any:
        source = args[0]
        if name == "cpu":
            target: Any = CPU
            rest: dict[str, Any] = {}
        elif name == "cuda":
            target, rest = CUDA0, {}
        else:
            device, dtype, non_blocking, memory_format = torch._C._nn._parse_to(*args[1:], **kwargs)
            target = device
            rest = {"dtype": dtype, "non_blocking": non_blocking}
            if memory_format is not None:
                rest["memory_format"] = memory_format
            if isinstance(args[1:2] and args[1], torch.Tensor) and self.on_device(args[1]):
                target = CUDA0
        rest = {k: v for k, v in rest.items() if v is not None}
        moved = torch.Tensor.to(source, **rest)
        if target is None:
            return self.mark(moved) if self.on_device(source) else moved
        if _is_cuda(target):
            if self.on_device(source):
                return moved
            return self.mark(moved.clone() if moved.untyped_storage()._cdata == source.untyped_storage()._cdata
                             else moved)  # fmt: skip
        if self.on_device(source):
            self.syncs[f"{name}(cpu)"] += 1
            return moved.clone() if self.on_device(moved) else moved
        return moved

    def _op(self, func: Any, name: str, args: Any, kwargs: dict[str, Any]) -> Any:
        made_on_cuda = False
        if "device" in kwargs and _is_cuda(kwargs["device"]):
            kwargs["device"] = CPU
            made_on_cuda = True
        tensors = [t for t in tree_flatten((args, kwargs))[0] if isinstance(t, torch.Tensor)]
        on = [t for t in tensors if self.on_device(t)]
        off = [t for t in tensors if not self.on_device(t) and not t.is_meta and t.dim() > 0]
        if on and name == "copy_":
            if not self.on_device(args[0]):
                self.syncs["copy_(cpu)"] += 1
            return func(*args, **kwargs)
        if on and off and not self.in_backward:
            shapes = [tuple(t.shape) for t in off]
            raise DeviceMixError(f"{name} mixes cuda:0 tensors with CPU tensors of shapes {shapes}")
        if on:
            self._count_sync(name, args, kwargs)
        out = func(*args, **kwargs)
        if on or made_on_cuda:
            self.mark(out)
        return out

    def _count_sync(self, name: str, args: Any, kwargs: dict[str, Any]) -> None:
        if (
            name in _SYNC_METHODS
            or name in _SIZE_FROM_DATA
            or (
                name == "repeat_interleave"
                and isinstance(args[1] if len(args) > 1 else kwargs.get("repeats"), torch.Tensor)
                and kwargs.get("output_size") is None
            )
        ):
            self.syncs[name] += 1
        elif name == "__getitem__" and any(
            isinstance(i, torch.Tensor) and i.dtype == torch.bool for i in tree_flatten(args[1])[0]
        ):
            self.syncs["bool_index"] += 1


@contextmanager
def fake_cuda_runtime(monkeypatch: Any) -> Iterator[FakeCuda]:
    """torch.cuda reporting one device, and the FakeCuda mode active for the block."""
    monkeypatch.setattr(torch.cuda, "is_available", lambda: True)
    monkeypatch.setattr(torch.cuda, "device_count", lambda: 1)
    mode = FakeCuda()
    with mode:
        yield mode
