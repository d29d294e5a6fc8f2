import os

import torch

# The tensors in these tests are small: on a 2-core machine, intra-op threading only adds sync overhead.
torch.set_num_threads(1)
os.environ.setdefault("MPLBACKEND", "Agg")
