"""Does a behaviour dataset cover the attribute ranges annotators will compare?

Every `segment_length`-step window inside an episode (non-overlapping by
default) is scored with the attribute scripts of `learning.data.attributes`
(speed: torso displacement over time; torso height: its mean), and the values
are binned over each target range. The dataset passes when every bin holds at
least `min_fraction` of all segments.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from learning.data.attributes import get_attribute, segment_attributes
from learning.data.datasets import BehaviourData, segment_starts
from learning.data.quantities import env_spec

# env -> attribute -> (low, high) that the segments must spread over.
COVERAGE_TARGETS: dict[str, dict[str, tuple[float, float]]] = {
    "walker": {"speed": (0.0, 3.0), "torso_height": (0.8, 1.2)},
    "hopper": {"speed": (0.0, 2.0), "jump_height": (1.25, 1.75)},
    "humanoid": {"speed": (0.0, 1.5), "head_height": (1.0, 1.6)},
}
BAR_WIDTH = 40  # characters of '#' for a bin holding every segment


@dataclass
class Histogram:
    """Segment counts of one attribute over equal bins of its target range."""

    attribute: str
    unit: str
    edges: np.ndarray  # (bins + 1,)
    counts: np.ndarray  # (bins,) segments whose value falls in each bin
    below: int  # segments under the range
    above: int  # segments over the range
    total: int  # all segments, the denominator of every fraction

    @property
    def fractions(self) -> np.ndarray:
        return self.counts / max(self.total, 1)

    def to_dict(self) -> dict:
        return {
            "attribute": self.attribute,
            "unit": self.unit,
            "edges": [round(float(edge), 4) for edge in self.edges],
            "counts": [int(count) for count in self.counts],
            "fractions": [round(float(f), 4) for f in self.fractions],
            "below": self.below,
            "above": self.above,
        }


@dataclass
class CoverageReport:
    env: str
    n_segments: int
    segment_length: int
    stride: int
    min_fraction: float
    histograms: dict[str, Histogram]
    values: dict[str, np.ndarray] = field(repr=False)  # per segment, (S,)
    failures: list[str]

    @property
    def passed(self) -> bool:
        return not self.failures

    def to_dict(self) -> dict:
        return {
            "env": self.env,
            "n_segments": self.n_segments,
            "segment_length": self.segment_length,
            "stride": self.stride,
            "min_fraction": self.min_fraction,
            "passed": self.passed,
            "failures": list(self.failures),
            "histograms": {
                name: histogram.to_dict() for name, histogram in self.histograms.items()
            },
        }

    def format(self) -> str:
        lines = [
            f"Coverage of a {self.env} dataset: {self.n_segments} segments of "
            f"{self.segment_length} steps (stride {self.stride}); every bin "
            f"needs at least {self.min_fraction:.1%} of them."
        ]
        for histogram in self.histograms.values():
            unit = f" ({histogram.unit})" if histogram.unit else ""
            low, high = histogram.edges[0], histogram.edges[-1]
            lines.append("")
            lines.append(f"{histogram.attribute}{unit} over [{low:g}, {high:g}]:")
            rows = [(f"below {low:g}", histogram.below, None)]
            for i, count in enumerate(histogram.counts):
                closing = "]" if i == len(histogram.counts) - 1 else ")"
                label = (
                    f"[{histogram.edges[i]:.2f}, {histogram.edges[i + 1]:.2f}{closing}"
                )
                rows.append((label, int(count), histogram.fractions[i]))
            rows.append((f"above {high:g}", histogram.above, None))
            for label, count, fraction in rows:
                share = count / max(histogram.total, 1)
                bar = "#" * int(round(share * BAR_WIDTH))
                flag = ""
                if fraction is not None and fraction < self.min_fraction:
                    flag = "  <-- too few"
                lines.append(f"  {label:>14} {count:6d} {share:6.1%} {bar}{flag}")
        lines.append("")
        if self.passed:
            lines.append("PASSED")
        else:
            lines.append("FAILED:")
            lines.extend(f"  - {reason}" for reason in self.failures)
        return "\n".join(lines)


def coverage_report(
    data: BehaviourData,
    *,
    segment_length: int = 100,
    bins: int = 6,
    stride: int | None = None,
    min_fraction: float = 0.02,
    targets: dict[str, tuple[float, float]] | None = None,
) -> CoverageReport:
    """Histogram the segments' attribute values over the target ranges."""
    env = data.env
    if targets is None:
        if env not in COVERAGE_TARGETS:
            known = ", ".join(sorted(COVERAGE_TARGETS))
            raise ValueError(f"no coverage targets for {env!r}; known: {known}")
        targets = COVERAGE_TARGETS[env]
    if not data.renderable:
        raise ValueError(
            f"{env} dataset has no joint positions (renderable=False); "
            "its coverage cannot be scored"
        )
    if bins < 1:
        raise ValueError(f"bins must be positive, got {bins}")
    stride = segment_length if stride is None else stride
    dt = float(data.metadata.get("control_timestep") or env_spec(env).control_dt)

    starts = segment_starts(data, segment_length, stride)
    values = {name: np.zeros(len(starts)) for name in targets}
    for i, start in enumerate(starts):
        window = slice(start, start + segment_length)
        scores = segment_attributes(env, data.qpos[window], data.qvel[window], dt)
        for name in targets:
            values[name][i] = scores[name]

    failures = []
    if len(starts) == 0:
        failures.append(f"no segment of {segment_length} steps fits inside any episode")
    histograms = {}
    for name, (low, high) in targets.items():
        edges = np.linspace(low, high, bins + 1)
        inside = (values[name] >= low) & (values[name] <= high)
        counts, _ = np.histogram(values[name][inside], bins=edges)
        histogram = Histogram(
            attribute=name,
            unit=get_attribute(env, name).unit,
            edges=edges,
            counts=counts,
            below=int(np.sum(values[name] < low)),
            above=int(np.sum(values[name] > high)),
            total=len(starts),
        )
        histograms[name] = histogram
        for i, fraction in enumerate(histogram.fractions):
            if len(starts) and fraction < min_fraction:
                failures.append(
                    f"{name} bin [{edges[i]:.2f}, {edges[i + 1]:.2f}] "
                    f"{histogram.unit} holds {counts[i]} of {len(starts)} segments "
                    f"({fraction:.1%}), below the required {min_fraction:.0%}"
                )
    return CoverageReport(
        env=env,
        n_segments=len(starts),
        segment_length=segment_length,
        stride=stride,
        min_fraction=min_fraction,
        histograms=histograms,
        values=values,
        failures=failures,
    )
