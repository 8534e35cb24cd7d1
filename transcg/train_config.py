"""DFNet training's settings: :class:`TrainConfig`, the paper's defaults, validated on construction.

Every field is a flag of ``scripts/train_dfnet.py`` or a key of its JSON ``--config``
(:meth:`TrainConfig.from_dict`; docs/dfnet.md, Training); the run itself is
:func:`transcg.train.train`. Sizes are (width, height) pixels, depths metres.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path

from transcg.config_dict import config_from_dict
from transcg.gated_dfnet import GatedHeightConfig
from transcg.loss import LossConfig
from transcg.model import INITS
from transcg.training_data import MASK_CROP_PROB, check_loss_region


@dataclass(frozen=True)
class TrainConfig:
    """Every training setting (paper defaults). ``batch_size`` is global over all processes."""

    data_root: str
    out_dir: str
    #: More datasets in the same layout, each with its own intrinsics (``generate_dataset.py --seed 1``):
    #: their train scenes join the training set and their validation scenes the validation set.
    #: ``data_root``'s test split stays the held-out one; their decoded caches go to
    #: ``cache_dir/<folder name>``.
    extra_data_roots: tuple[str, ...] = ()
    epochs: int = 40
    batch_size: int = 32
    lr: float = 1e-3
    weight_decay: float = 0.01
    milestones: tuple[int, ...] = (5, 15, 25, 35)
    gamma: float = 0.2
    beta: float = 0.001
    #: The depth term's norm (``transcg.loss.DEPTH_NORMS``): "mse" as the paper, "l1" or "huber".
    depth_norm: str = "mse"
    #: Where "huber" turns linear, metres (``transcg.loss.LossConfig.huber_delta``).
    huber_delta: float = 0.05
    #: The transparent mask's weight in the depth term against the other loss pixels' 1
    #: (``transcg.loss.LossConfig.mask_weight``; the paper's plain mean is 1).
    mask_weight: float = 1.0
    #: Pixels of the depth loss (``transcg.training_data.LOSS_REGIONS``): "official" as the paper,
    #: "all" valid ground truth for simulated datasets.
    loss_region: str = "official"
    image_size: tuple[int, int] = (320, 240)
    depth_min: float = 0.3
    depth_max: float = 1.5
    cameras: tuple[int, ...] = (1, 2)
    scene_types: tuple[str, ...] | None = None
    augment: bool = True
    eval_split: str | None = "val"
    val_fraction: float = 0.1
    eval_every: int = 1
    crop_size: tuple[int, int] | None = None
    precision: str = "auto"
    channels_last: bool = True
    cache_dir: str | None = None
    threads: int | None = None
    max_steps_per_epoch: int | None = None
    num_workers: int = 2
    seed: int = 0
    device: str = "auto"
    resume: bool = True
    progress: bool = True
    model: dict = field(default_factory=lambda: {"hidden": 64, "num_layers": 5, "growth": 12})
    #: DFNet initialisation from scratch: "default" (PyTorch's) or "official" (xavier-normal dense blocks).
    init: str = "default"
    #: A weights file (``save_weights`` format) to start from instead of ``init``: a longer schedule
    #: or a fine-tune after a finished run. A checkpoint in ``out_dir`` (resuming) takes precedence.
    #: For a ``variant`` run, DFNet weights start every backbone layer but the last convolution.
    init_weights: str | None = None
    #: Train :class:`transcg.gated_dfnet.GatedHeightDFNet` with these ``GatedHeightConfig`` fields
    #: (e.g. ``{"target": "height", "gate": true}``) instead of ``model``'s DFNet; None: DFNet.
    variant: dict | None = None
    #: Weight of the gate's BCE against the transparent mask (``LossConfig.mask_bce_weight``).
    mask_bce_weight: float = 0.0
    #: Weight of the ungated prediction's depth term on the glass (``LossConfig.prediction_weight``).
    prediction_weight: float = 0.0
    #: Weight of depth errors in front of the truth against those behind (``LossConfig.front_weight``).
    front_weight: float = 1.0
    #: Extra weight of a glass pixel by its true height (``LossConfig.tall_weight``, ``tall_scale_m``).
    tall_weight: float = 0.0
    tall_scale_m: float = 0.15
    #: Weight of the height's pixel-to-pixel change on the glass (``LossConfig.height_grad_weight``,
    #: ``height_grad_max_step_m``).
    height_grad_weight: float = 0.0
    height_grad_max_step_m: float = 0.01
    #: Share of the training crops centred on a transparent pixel (``crop_size`` only).
    mask_crop_prob: float = MASK_CROP_PROB
    #: Full-size training frames (spread evenly over the training set) that BatchNorm's running
    #: statistics are recomputed on before every evaluation and after the last epoch
    #: (:func:`transcg.batchnorm.recalibrate_batchnorm`); 0 keeps the running averages of the
    #: training batches, which describe crops when ``crop_size`` is set.
    bn_recalibration_frames: int = 32

    def __post_init__(self):
        for name in ("epochs", "batch_size", "eval_every"):
            if getattr(self, name) < (0 if name == "eval_every" else 1):
                raise ValueError(f"TrainConfig.{name} must be positive, got {getattr(self, name)}")
        if not (self.lr > 0 and 0 < self.gamma <= 1 and self.weight_decay >= 0 and self.beta >= 0):
            raise ValueError("TrainConfig: need lr > 0, 0 < gamma <= 1, weight_decay >= 0, beta >= 0")
        if list(self.milestones) != sorted(self.milestones):
            raise ValueError(f"TrainConfig.milestones must be increasing, got {self.milestones}")
        if not 0 <= self.depth_min < self.depth_max:
            raise ValueError(f"TrainConfig: need 0 <= depth_min < depth_max, got {self.depth_min}, {self.depth_max}")
        if self.max_steps_per_epoch is not None and self.max_steps_per_epoch < 1:
            raise ValueError("TrainConfig.max_steps_per_epoch must be >= 1 or None")
        if self.eval_split not in (None, "val", "test"):
            raise ValueError(f"TrainConfig.eval_split must be 'val', 'test' or None, got {self.eval_split!r}")
        self.loss_config()  # validates them
        check_loss_region(self.loss_region)
        if self.init not in INITS:
            raise ValueError(f"TrainConfig.init must be one of {INITS}, got {self.init!r}")
        if self.variant is not None:
            self.variant_config()  # validates it
        if self.bn_recalibration_frames < 0:
            raise ValueError(f"TrainConfig.bn_recalibration_frames must be >= 0, got {self.bn_recalibration_frames}")
        if not 0.0 <= self.mask_crop_prob <= 1.0:
            raise ValueError(f"TrainConfig.mask_crop_prob must be a probability, got {self.mask_crop_prob}")
        if self.eval_split == "val" and self.val_fraction <= 0:
            raise ValueError("TrainConfig.eval_split='val' needs val_fraction > 0")
        roots = [Path(r).resolve() for r in (self.data_root, *self.extra_data_roots)]
        if len({r.name for r in roots}) != len(roots):
            raise ValueError(f"TrainConfig: data_root and extra_data_roots must be different folders "
                             f"with different names (their caches are kept by name), got {[str(r) for r in roots]}")

    def loss_config(self) -> LossConfig:
        """The loss settings of this run."""
        return LossConfig(beta=self.beta, depth_norm=self.depth_norm, mask_weight=self.mask_weight,
                          huber_delta=self.huber_delta, mask_bce_weight=self.mask_bce_weight,
                          prediction_weight=self.prediction_weight, front_weight=self.front_weight,
                          tall_weight=self.tall_weight, tall_scale_m=self.tall_scale_m,
                          height_grad_weight=self.height_grad_weight,
                          height_grad_max_step_m=self.height_grad_max_step_m)

    def variant_config(self) -> GatedHeightConfig | None:
        """The variant network's config (``model``'s size unless ``variant`` sets it), or None for DFNet."""
        if self.variant is None:
            return None
        if not isinstance(self.variant, dict):
            raise ValueError(f"TrainConfig.variant must be a JSON object of GatedHeightConfig fields, got {self.variant!r}")
        size = {k: v for k, v in self.model.items() if k in ("hidden", "num_layers", "growth")}
        return GatedHeightConfig.from_dict({**size, **self.variant}, "TrainConfig.variant")

    def needs_plane(self) -> bool:
        """Whether the samples must carry the table plane (a height target)."""
        variant = self.variant_config()
        return variant is not None and variant.target == "height"

    @classmethod
    def from_dict(cls, values: dict, where: str = "TrainConfig") -> "TrainConfig":
        """Build from a dict (e.g. a JSON file) with :func:`transcg.config_dict.config_from_dict`:
        lists become tuples; unknown keys and missing required ones are a ValueError naming ``where``."""
        return config_from_dict(cls, values, where)

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

