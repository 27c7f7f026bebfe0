"""Every loader of model.pt / epoch-*.pt / set-predictor checkpoints says what is wrong with which file."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
import torch

from dtnt_pipeline.model.inference import CHECKPOINT_FIX, load_payload, load_stage1, read_checkpoint
from dtnt_pipeline.model.setpred_checkpoint import load_predictor, read_setpred_checkpoint
from dtnt_pipeline.train.checkpoint import load_checkpoint

LOADERS: list[Callable[[Path], Any]] = [load_payload, read_checkpoint, load_stage1, read_setpred_checkpoint,
                                        load_predictor, load_checkpoint]  # fmt: skip


def _cases(tmp_path: Path) -> dict[str, tuple[Path, str]]:
    good = tmp_path / "good.pt"
    torch.save({"w": torch.zeros(5000)}, good)
    data = good.read_bytes()
    contents = {
        "truncated": (data[: len(data) // 3], f"is truncated or corrupt ({len(data) // 3:,} bytes"),
        "text": (b"101\n", "is not a torch checkpoint (it starts with b'101\\n'"),
        "empty": (b"", "is empty (0 bytes"),
        "junk pickle": (b"\x80\x02junkjunk", "is not a torch checkpoint"),
    }
    out = {}
    for name, (content, said) in contents.items():
        path = tmp_path / f"{name.replace(' ', '_')}.pt"
        path.write_bytes(content)
        out[name] = (path, said)
    out["missing"] = (tmp_path / "nope.pt", "does not exist")
    out["directory"] = (tmp_path, "is a directory")
    return out


@pytest.mark.parametrize("loader", LOADERS, ids=lambda f: f.__name__)
def test_every_loader_names_the_file_and_the_problem(tmp_path: Path, loader: Callable[[Path], Any]) -> None:
    for name, (path, said) in _cases(tmp_path).items():
        with pytest.raises(ValueError) as info:
            loader(path)
        message = str(info.value)
        assert message.startswith(f"checkpoint {path} "), (name, message)
        assert str(path) in message and said in message and CHECKPOINT_FIX in message, (name, message)
        assert "\n" not in message and "Errno" not in message
