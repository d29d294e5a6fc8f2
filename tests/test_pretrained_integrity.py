"""The weights checksum of a pretrained directory: a flipped byte inside the tensor data, a missing
checksum, and the shipped filter's own file.

Error-message assertions look at the message with every path removed from it (the ``error_text``
fixture of conftest.py): ``tmp_path`` contains the test's name, so a pattern could otherwise match the
path instead of the message.
"""

from __future__ import annotations

import hashlib
import json
import shutil
from importlib import resources
from pathlib import Path

import pytest
import torch

import tactile_bayes as tb
from tactile_bayes import ConvTransition, HistogramFilter, PretrainedError
from tactile_bayes.observation import GaussianHeightObservation
from tactile_bayes.pretrained import CONFIG_NAME, WEIGHTS_NAME


def _saved_filter(path: Path) -> Path:
    torch.manual_seed(0)
    conv = ConvTransition(kernel_size=5)
    with torch.no_grad():
        conv.logits.normal_()
    HistogramFilter(conv, GaussianHeightObservation(0.1)).save_pretrained(path)
    return path


def flip_a_tensor_byte(weights: Path) -> int:
    """XOR one byte in the middle of the tensor data (past safetensors' 8-byte length and JSON header);
    returns its offset. The header stays valid, so only the checksum can notice."""
    blob = bytearray(weights.read_bytes())
    header = int.from_bytes(blob[:8], "little")
    start = 8 + header
    assert len(blob) > start + 4, "no tensor data to corrupt"
    at = start + (len(blob) - start) // 2
    blob[at] ^= 0xFF
    weights.write_bytes(bytes(blob))
    return at


def _edit_config(path: Path, edit) -> None:
    cfg = json.loads((path / CONFIG_NAME).read_text())
    edit(cfg)
    (path / CONFIG_NAME).write_text(json.dumps(cfg))


def test_a_flipped_byte_in_the_tensor_data_is_refused(tmp_path, error_text):
    d = _saved_filter(tmp_path / "f")
    flip_a_tensor_byte(d / WEIGHTS_NAME)
    from safetensors.torch import load

    load((d / WEIGHTS_NAME).read_bytes())  # still a well-formed safetensors file: only the checksum can tell
    with pytest.raises(PretrainedError) as ei:
        tb.from_pretrained(d)
    assert "checksum" in error_text(ei)


def test_a_flipped_byte_in_the_shipped_filter_is_refused(tmp_path, error_text):
    src = resources.files("tactile_bayes") / "pretrained" / "tabletop"
    with resources.as_file(src) as p:
        shutil.copytree(p, tmp_path / "tabletop")
    tb.from_pretrained(tmp_path / "tabletop")  # the copy loads
    flip_a_tensor_byte(tmp_path / "tabletop" / WEIGHTS_NAME)
    with pytest.raises(PretrainedError) as ei:
        tb.from_pretrained(tmp_path / "tabletop")
    assert "checksum" in error_text(ei)


def test_the_shipped_filters_match_their_recorded_checksums():
    names = tb.available_pretrained()
    assert "tabletop" in names
    for name in names:
        with resources.as_file(resources.files("tactile_bayes") / "pretrained" / name) as p:
            cfg = json.loads((p / CONFIG_NAME).read_text())
            digest = hashlib.sha256((p / WEIGHTS_NAME).read_bytes()).hexdigest()
        assert cfg.get("weights_sha256") == digest, name


def test_a_missing_checksum_is_refused(tmp_path, error_text):
    """Needs the hardening change (issue 10: "require the checksum"): without it a config with no
    ``weights_sha256`` loads any weights, a flipped byte included."""
    d = _saved_filter(tmp_path / "f")
    _edit_config(d, lambda c: c.pop("weights_sha256"))
    flip_a_tensor_byte(d / WEIGHTS_NAME)
    with pytest.raises(PretrainedError) as ei:
        tb.from_pretrained(d)
    msg = error_text(ei)
    assert "checksum" in msg or "weights_sha256" in msg, msg


def test_a_wrong_checksum_names_the_problem_not_the_path(tmp_path, error_text):
    d = _saved_filter(tmp_path / "no_words_here")
    _edit_config(d, lambda c: c.update(weights_sha256="0" * 64))
    with pytest.raises(PretrainedError) as ei:
        tb.from_pretrained(d)
    msg = error_text(ei)
    assert "checksum" in msg and "<path>" in msg  # the file is named, and the problem is in the text


def test_error_text_leaves_the_message_and_drops_the_paths(error_text):
    err = PretrainedError("/tmp/pytest-0/test_truncated_weights0/f/model.safetensors: checksum mismatch")
    assert error_text(err) == "<path>: checksum mismatch"
    assert "truncated" not in error_text(err) and "safetensors" not in error_text(err)
