import os

import torch

# `make test` runs the suite on two pytest-xdist workers, one torch thread each (the machine has two cores); a
# single-process run uses both cores in torch instead
torch.set_num_threads(1 if os.environ.get("PYTEST_XDIST_WORKER") else 2)
