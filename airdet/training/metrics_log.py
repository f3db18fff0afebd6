"""The training metrics log: JSONL (one object per logged iteration) and TensorBoard scalars."""
from __future__ import annotations

import json
from pathlib import Path


class MetricsLog:
    """JSONL metrics (one object per logged iteration) and TensorBoard scalars, on the main rank only."""

    def __init__(self, out_dir: Path, enabled: bool, start_iter: int) -> None:
        self.enabled = enabled
        self.path = out_dir / "metrics.jsonl"
        self.tb = None
        if not enabled:
            return
        if self.path.exists():  # a resumed run rewrites what came after its checkpoint
            keep = [ln for ln in self.path.read_text().splitlines() if ln and json.loads(ln)["iteration"] <= start_iter]
            self.path.write_text("".join(ln + "\n" for ln in keep))
        try:
            from torch.utils.tensorboard import SummaryWriter

            self.tb = SummaryWriter(str(out_dir / "tensorboard"), purge_step=start_iter + 1)
        except ImportError:  # tensorboard is a dependency; keep training if someone removed it
            self.tb = None

    def write(self, iteration: int, values: dict[str, float]) -> None:
        if not self.enabled:
            return
        with self.path.open("a") as f:
            f.write(json.dumps({"iteration": iteration, **values}) + "\n")
        if self.tb is not None:
            for k, v in values.items():
                self.tb.add_scalar(k, v, iteration)

    def close(self) -> None:
        if self.tb is not None:
            self.tb.close()
