"""The dataset of ``scripts/dataset.py`` as a ``torch.utils.data.Dataset``."""

from __future__ import annotations

import os
from collections.abc import Callable
from pathlib import Path

import torch
from torch import Tensor
from torch.utils.data import Dataset

from torchcalli.data.build import check_shards, read_index
from torchcalli.errors import TorchcalliError
from torchcalli.imaging import composite
from torchcalli.io import parse_json
from torchcalli.traj import MAX_ORDER

#: Nodes of the highest order: the padded node axis.
NODES = MAX_ORDER + 1


def _pad_last(x: Tensor, width: int, fill: float = 0) -> Tensor:
    return torch.cat((x, x.new_full((*x.shape[:-1], width - x.shape[-1]), fill)), -1)


class TrajectoryDataset(Dataset):
    """Optimised characters of a dataset folder, one item a character.

    The shards are opened lazily and memory-mapped (safetensors); an item reads
    only its own tensors. Characters that failed are left out. The shards of the
    kept characters are checked once, here, against the sha256 the index holds
    (:func:`~torchcalli.data.build.check_shards`): a missing or damaged one is refused.

    Args:
        root: the ``out`` folder of ``scripts/dataset.py``.
        min_strokes, max_strokes: keep characters with that many strokes.
        min_iou: keep characters whose optimised IoU at 512 px is at least this.
        where: any other filter, on the index row (a dict; see
            :func:`~torchcalli.data.build.read_index`).

    An item is a dict:
        ``char`` (str); ``glyph`` (H, W) float32 in [0, 1], the character's
        reference ink; ``masks`` (S, H, W) float32, each stroke's reference;
        ``optimized`` (S, H, W) float32, what the optimised brush paints;
        ``nodes`` (S, 3, 9) mm with ``node_mask`` (S, 9) bool (order N: N + 1
        nodes); ``orders`` (S,) int64; ``trajectory`` (S, M, 3) mm; ``metrics``
        (dict), the character's ``Result.metrics``.
        Images are stored as uint8, so they come back in steps of 1/255.
    """

    def __init__(
        self,
        root: str | os.PathLike,
        min_strokes: int | None = None,
        max_strokes: int | None = None,
        min_iou: float | None = None,
        where: Callable[[dict], bool] | None = None,
    ) -> None:
        self.root = Path(root)
        if not (self.root / "index.jsonl").is_file():
            raise TorchcalliError(
                f"{self.root} holds no index.jsonl: make it with python scripts/dataset.py "
                f"out={self.root}"
            )
        rows = [r for r in read_index(self.root) if r["status"] == "ok"]
        if min_strokes is not None:
            rows = [r for r in rows if r["strokes"] >= min_strokes]
        if max_strokes is not None:
            rows = [r for r in rows if r["strokes"] <= max_strokes]
        if min_iou is not None:
            rows = [r for r in rows if r["iou_512"] >= min_iou]
        if where is not None:
            rows = [r for r in rows if where(r)]
        bad = check_shards(self.root, rows)
        if bad:
            shard, why = next(iter(bad.items()))
            raise TorchcalliError(
                f"{self.root / shard} {why}: run python scripts/dataset.py out={self.root} "
                "again with its settings to redo it"
            )
        self.rows = rows
        self._open: dict[str, object] = {}

    def __len__(self) -> int:
        return len(self.rows)

    def _tensor(self, shard: str, key: str) -> Tensor:
        from safetensors import safe_open

        if shard not in self._open:  # one handle per shard, per worker process
            self._open[shard] = safe_open(str(self.root / shard), framework="pt")
        return self._open[shard].get_tensor(key)

    def __getitem__(self, i: int) -> dict:
        row = self.rows[i]
        get = lambda name: self._tensor(row["shard"], f"{row['codepoint']}/{name}")  # noqa: E731
        masks = get("reference").float() / 255.0
        orders = get("orders")
        nodes = get("nodes")
        if f"{row['codepoint']}/breaks" in self._open[row["shard"]].keys():
            breaks = get("breaks")
        else:  # written before pieces: every stroke one polynomial
            breaks = torch.tensor([[0.0, 1.0]], dtype=torch.float64).expand(len(orders), 2)
        columns = ((breaks >= 0).sum(1) - 1) * orders + 1  # P N + 1
        nodes = _pad_last(nodes, max(NODES, nodes.shape[2]))
        node_mask = torch.arange(nodes.shape[-1])[None] < columns[:, None]
        return {
            "char": row["char"],
            "glyph": composite(masks),
            "masks": masks,
            "optimized": get("optimized").float() / 255.0,
            "nodes": nodes,
            "node_mask": node_mask,
            "orders": orders,
            "breaks": breaks,
            "trajectory": get("trajectory"),
            "metrics": parse_json(
                self._open[row["shard"]].metadata()[row["codepoint"]], str(self.root / row["shard"])
            ),
        }

    def __getstate__(self) -> dict:  # DataLoader workers open their own handles
        return {**self.__dict__, "_open": {}}


def collate(items: list[dict]) -> dict:
    """Batch items with different stroke counts: strokes padded with zeros to the most.

    Returns:
        ``chars`` and ``metrics`` (lists of B), ``glyph`` (B, H, W), ``stroke_mask``
        (B, S) bool, and ``masks``, ``optimized`` (B, S, H, W), ``nodes`` (B, S, 3, K)
        (K = 9, order 8, or more where a stroke is in pieces), ``node_mask`` (B, S, K),
        ``orders`` (B, S), ``breaks`` (B, S, P_max + 1) (each stroke's pieces, -1
        after its last break), ``trajectory`` (B, S, M, 3).
    """
    s = max(item["orders"].shape[0] for item in items)

    def pad(name: str, fill: float = 0) -> Tensor:
        out = []
        width = max(item[name].shape[-1] for item in items)  # nodes, breaks of pieces
        for item in items:
            x = item[name] if item[name].ndim < 2 else _pad_last(item[name], width, fill)
            out.append(torch.cat((x, x.new_full((s - x.shape[0], *x.shape[1:]), fill))))
        return torch.stack(out)

    batch = {name: pad(name) for name in ("masks", "optimized", "nodes", "node_mask", "orders")}
    batch["breaks"] = pad("breaks", -1.0)
    batch["trajectory"] = pad("trajectory")
    batch["glyph"] = torch.stack([item["glyph"] for item in items])
    batch["stroke_mask"] = torch.stack(
        [torch.arange(s) < item["orders"].shape[0] for item in items]
    )
    batch["chars"] = [item["char"] for item in items]
    batch["metrics"] = [item["metrics"] for item in items]
    return batch
