"""Training metrics to workdir/metrics.jsonl (one JSON object a line) and TensorBoard events."""

import json
from pathlib import Path

from tensorboardX import SummaryWriter


class MetricsWriter:
    """write(kind, step, values) appends {'kind', 'step', **values}; disabled off process 0."""

    def __init__(self, workdir, enabled=True):
        self.enabled = enabled
        if enabled:
            self.writer = SummaryWriter(str(Path(workdir) / "tensorboard"))
            self.file = open(Path(workdir) / "metrics.jsonl", "a")

    def write(self, kind, step, values):
        if not self.enabled:
            return
        for k, v in values.items():
            self.writer.add_scalar(f"{kind}/{k}", v, step)
        self.file.write(json.dumps({"kind": kind, "step": step, **values}) + "\n")
        self.file.flush()

    def close(self):
        if self.enabled:
            self.writer.close()
            self.file.close()


def read(workdir, kind=None, name="metrics.jsonl"):
    """The records of workdir/metrics.jsonl (or another file `name` there), optionally of one kind."""
    path = Path(workdir) / name
    if not path.exists():
        return []
    records = [json.loads(line) for line in path.read_text().splitlines() if line.strip()]
    return [r for r in records if kind is None or r["kind"] == kind]
