import os
import re

import pytest
import torch

# The tensors in these tests are small: on a 2-core machine, intra-op threading only adds sync overhead.
torch.set_num_threads(1)
os.environ.setdefault("MPLBACKEND", "Agg")

_PATH = re.compile(r"/[^\s:'\"]+")


def message_without_paths(err: BaseException) -> str:
    """An error's text with every absolute path replaced by ``<path>``.

    Why: ``tmp_path`` contains the test's name and the weights file is ``model.safetensors``, so a
    ``match=`` on words such as "truncated", "checksum" or "safetensors" can match a path in the message
    instead of the message itself, and then passes whatever the message says.
    """
    return _PATH.sub("<path>", str(err))


@pytest.fixture
def error_text():
    """``error_text(excinfo_or_exception)``: the message without paths (see :func:`message_without_paths`)."""

    def text(e) -> str:
        return message_without_paths(getattr(e, "value", e))

    return text
