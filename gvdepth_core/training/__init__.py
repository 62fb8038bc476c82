"""Training, in one home: configs as data (``config``), the data mix and micro-batches (``data``), augmentation
(``augment``, ``copy_paste``), the losses (``losses``), the view-synthesis warp (``warp``) and the loop (``loop``).
Nothing here imports the checkpoint-free layers back (checkpoint, layout_prior), so there are no import circles."""
from .config import TrainConfig, adapt_config, bundled_recipe, finetune_config, resumed_config
from .data import CachedSamples, build_dataset
from .loop import TrainResult, train

__all__ = ["CachedSamples", "adapt_config", "TrainConfig", "TrainResult", "build_dataset", "bundled_recipe", "finetune_config", "resumed_config", "train"]
