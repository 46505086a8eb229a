"""Datasets of optimised brush trajectories (``scripts/dataset.py``), and the package's
character data (``hanzi/``).

    from torch.utils.data import DataLoader
    from torchcalli.data import TrajectoryDataset, collate
    loader = DataLoader(TrajectoryDataset("dataset/"), batch_size=8, collate_fn=collate)
"""

from torchcalli.data.dataset import TrajectoryDataset, collate

__all__ = ["TrajectoryDataset", "collate"]
