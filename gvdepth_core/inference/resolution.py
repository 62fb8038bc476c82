"""The input height a model runs at: the band a checkpoint was trained on, and the one user setting that picks
a height (``-1`` the model's, ``0`` native, else rows), parsed and resolved here only."""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any

#: The fewest rows the network takes (its stride, 32: one pixel at the deepest encoder stage).
MIN_ROWS = 32


@dataclass(frozen=True)
class ResolutionBand:
    """The input heights (rows) a model was trained on and the height it is best run at."""

    train_heights: tuple[int, int]
    inference_height: int
    #: "checkpoint" when the file records the band, else where the fallback came from
    source: str = "checkpoint"

    def __post_init__(self) -> None:
        lo, hi = (int(h) for h in self.train_heights)
        if not MIN_ROWS <= lo <= hi:
            raise ValueError(f"training heights (height_range) {self.train_heights} must be increasing and >= {MIN_ROWS}")
        if int(self.inference_height) < MIN_ROWS:
            raise ValueError(f"inference_height must be at least {MIN_ROWS} rows, got {self.inference_height}")
        object.__setattr__(self, "train_heights", (lo, hi))
        object.__setattr__(self, "inference_height", int(self.inference_height))

    def contains(self, height: int) -> bool:
        return self.train_heights[0] <= height <= self.train_heights[1]

    def to_dict(self) -> dict[str, Any]:
        return {"train_heights": list(self.train_heights), "inference_height": self.inference_height}


def network_size(rows: int, height: int, width: int) -> tuple[int, int]:
    """The network's input (rows, columns) for a ``height`` x ``width`` image run at ``rows``: the aspect ratio
    kept, as the predictor resizes."""
    return rows, width if rows == height else max(1, round(width * rows / height))


@dataclass(frozen=True)
class InferenceHeight:
    """A requested inference height: ``-1`` (:attr:`MODEL`) the height the model's band recommends, ``0``
    (:attr:`NATIVE`) the image's own, else that many rows (at least :data:`MIN_ROWS`). The node parameter, every
    CLI flag and the Predictor take this one encoding; :meth:`parse` is the one place that reads it."""

    value: int = -1

    MODEL = -1
    NATIVE = 0

    def __post_init__(self) -> None:
        if isinstance(self.value, bool) or not isinstance(self.value, int):
            raise TypeError(f"inference height must be an int, got {self.value!r}")
        if self.value < -1 or 0 < self.value < MIN_ROWS:
            raise ValueError(f"inference height must be -1 (the model's), 0 (native) or at least {MIN_ROWS} rows, "
                             f"got {self.value}")

    @classmethod
    def parse(cls, value: "InferenceHeight | int | str") -> "InferenceHeight":
        """From a setting: an int, its text, or "model" / "native"."""
        if isinstance(value, InferenceHeight):
            return value
        if isinstance(value, str):
            words = {"model": cls.MODEL, "native": cls.NATIVE}
            text = value.strip().lower()
            if text in words:
                return cls(words[text])
            try:
                value = int(text)
            except ValueError:
                raise ValueError(f"inference height must be -1, 0, a row count, 'model' or 'native', got {value!r}") from None
        return cls(value)

    def rows(self, band: ResolutionBand | None, native_rows: int) -> int:
        """The rows the network runs at for an image of ``native_rows``: the band's recommendation (native for a
        model that records none, such as one just built), the image's own, or the rows asked for."""
        if self.value == self.MODEL:
            return band.inference_height if band is not None else native_rows
        return native_rows if self.value == self.NATIVE else self.value

    def describe(self, band: ResolutionBand | None) -> str:
        """For logs and diagnostics: "192" (rows), "native"; the model's says which rows it resolves to."""
        if self.value == self.MODEL:
            return str(band.inference_height) if band is not None else "native"
        return "native" if self.value == self.NATIVE else str(self.value)
