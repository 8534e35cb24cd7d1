"""A torch ``Dataset`` over a TransCG-layout folder with the paper's preprocessing and augmentation.

Preprocessing follows the paper (Sec. IV): images resized (nearest) to the working size (default
320×240), depth outside [depth_min, depth_max] set to 0 (invalid), raw depth fed to the network in
metres, a loss mask that is the transparent mask ∩ valid ground truth in cluttered scenes and all
valid ground truth in isolated ones (``loss_region="all"``: all valid ground truth everywhere,
for simulated data). It differs from the official loader, which also fills holes
by nearest-neighbour interpolation, min–max normalises depth per image and drops raw depth outside
mean ± c·std. Unlike the official loader, the intrinsics returned are scaled to the working size
and follow the flips, rotations and crops, so normals computed from them are right.

Splits: ``"train"`` and ``"test"`` as the dataset's metadata lists them, and ``"val"``: a seeded
share of the *training* scenes (``val_fraction``, see :func:`validation_scenes`), held out of
``"train"`` so that checkpoints are chosen without looking at the test split (held-out objects).

For CPU training, ``crop_size`` cuts a random window (DFNet is fully convolutional) and
``cache_dir`` keeps every sample decoded and resized at the working size (``prepare_cache``), so
that loading never starves the step.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import torch
from torch.utils.data import ConcatDataset, Dataset

from transcg.layout import native_image_size, read_intrinsics, read_metadata, read_sample, sample_index
from transcg.geometry import scale_intrinsics
from transcg.io import atomic_path
from transcg.table_plane import fit_table_plane

#: Splits a :class:`TransCGDataset` serves ("val" is carved out of the dataset's train scenes).
DATA_SPLITS = ("train", "val", "test")
#: Share of the mask-centred crops (the rest are uniform): cluttered scenes' loss lives on the mask.
MASK_CROP_PROB = 0.8
#: Which pixels carry the depth loss. "official": the transparent mask in cluttered scenes, all valid
#: ground truth in isolated ones (the paper's loader: TransCG's real ground truth outside the objects
#: is sensor depth, trusted only in isolated scenes). "all": every valid ground-truth pixel, for
#: simulated data, whose rendered ground truth is exact everywhere, so that the network also learns
#: to keep the table and the opaque clutter where the sensor had them right.
LOSS_REGIONS = ("official", "all")


def check_loss_region(loss_region: str) -> None:
    """Raise ValueError unless ``loss_region`` is one of :data:`LOSS_REGIONS`."""
    if loss_region not in LOSS_REGIONS:
        raise ValueError(f"loss_region must be one of {LOSS_REGIONS}, got {loss_region!r}")


@dataclass(frozen=True)
class Augmentation:
    """Training augmentations (paper: flips, rotation, noise, chromatic changes in HLS space).

    Attributes:
        flip_prob: probability of each of the horizontal and vertical flips.
        rotation_deg: maximum absolute in-plane rotation about the principal point, degrees.
        color_prob: probability of the HLS jitter + noise pair on the RGB image.
        hue, lightness, saturation: maximum shifts (fractions of the channel's range).
        noise_level: maximum Gaussian noise sigma as a fraction of 255.
    """

    flip_prob: float = 0.5
    rotation_deg: float = 10.0
    color_prob: float = 0.8
    hue: float = 0.05
    lightness: float = 0.1
    saturation: float = 0.1
    noise_level: float = 0.1

    def __post_init__(self):
        for name in ("flip_prob", "color_prob"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ValueError(f"Augmentation.{name} must be a probability, got {getattr(self, name)}")
        if self.rotation_deg < 0 or self.noise_level < 0:
            raise ValueError("Augmentation.rotation_deg and noise_level must be non-negative")


def hls_jitter(rgb: np.ndarray, rng: np.random.Generator, aug: Augmentation) -> np.ndarray:
    """Shift hue, lightness and saturation of a uint8 RGB image by random amounts."""
    hls = cv2.cvtColor(rgb, cv2.COLOR_RGB2HLS).astype(np.float32)
    d_h, d_l, d_s = rng.uniform(-1.0, 1.0, 3) * np.array([aug.hue * 180, aug.lightness * 255, aug.saturation * 255])
    hls[..., 0] = np.mod(hls[..., 0] + d_h, 180.0)
    hls[..., 1] = np.clip(hls[..., 1] + d_l, 0, 255)
    hls[..., 2] = np.clip(hls[..., 2] + d_s, 0, 255)
    return cv2.cvtColor(hls.astype(np.uint8), cv2.COLOR_HLS2RGB)


def add_noise(rgb: np.ndarray, rng: np.random.Generator, level: float) -> np.ndarray:
    """Add grey Gaussian noise with sigma uniform in [0, level·255] to a uint8 RGB image."""
    sigma = rng.uniform(0.0, level) * 255.0
    noise = rng.normal(0.0, sigma, rgb.shape[:2])[..., None]
    return np.clip(rgb.astype(np.float32) + noise, 0, 255).astype(np.uint8)


def _flip(maps: dict, K: np.ndarray, axis: int) -> tuple[dict, np.ndarray]:
    """Flip every map along ``axis`` (1: left-right, 0: up-down) and mirror the principal point."""
    row = 0 if axis == 1 else 1  # K[0, 2] = cx goes with columns, K[1, 2] = cy with rows
    size = maps["depth"].shape[axis]
    K = K.copy()
    K[row, 2] = size - 1 - K[row, 2]
    return {k: np.ascontiguousarray(np.flip(v, axis=axis)) for k, v in maps.items()}, K


def _rotate(maps: dict, K: np.ndarray, angle_deg: float) -> dict:
    """Rotate every map about the principal point (a roll of the camera about its optical axis)."""
    h, w = maps["depth"].shape
    M = cv2.getRotationMatrix2D((float(K[0, 2]), float(K[1, 2])), angle_deg, 1.0)
    out = {}
    for k, v in maps.items():
        src = v.astype(np.uint8) if v.dtype == bool else v
        rot = cv2.warpAffine(src, M, (w, h), flags=cv2.INTER_NEAREST, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
        out[k] = rot.astype(bool) if v.dtype == bool else rot
    return out


def augment(maps: dict, K: np.ndarray, rng: np.random.Generator, aug: Augmentation) -> tuple[dict, np.ndarray]:
    """Apply the training augmentations to aligned maps (``rgb``, ``depth``, ``depth_gt``, ``mask``)."""
    maps = dict(maps)
    if rng.random() < aug.color_prob:
        maps["rgb"] = add_noise(hls_jitter(maps["rgb"], rng, aug), rng, aug.noise_level)
    for axis in (1, 0):
        if rng.random() < aug.flip_prob:
            maps, K = _flip(maps, K, axis)
    if aug.rotation_deg > 0:
        maps = _rotate(maps, K, float(rng.uniform(-aug.rotation_deg, aug.rotation_deg)))
    return maps, K


def to_sample_dict(rgb, depth, depth_gt, mask, K, cluttered: bool, depth_min: float, depth_max: float,
                   loss_region: str = "official") -> dict:
    """Build the training dict (see :class:`TransCGDataset`) from maps already at the working size."""
    check_loss_region(loss_region)
    def clip_range(d):
        return np.where((d >= depth_min) & (d <= depth_max), d, 0.0).astype(np.float32)

    depth, depth_gt = clip_range(depth), clip_range(depth_gt)
    zero_mask = depth_gt > 0
    initial_loss_mask = mask & zero_mask
    return {
        "rgb": torch.from_numpy(rgb.astype(np.float32).transpose(2, 0, 1) / 255.0),
        "depth": torch.from_numpy(depth),
        "depth_gt": torch.from_numpy(depth_gt),
        "depth_gt_mask": torch.from_numpy(mask.copy()),
        "scene_mask": torch.tensor(bool(cluttered)),
        "zero_mask": torch.from_numpy(zero_mask),
        "initial_loss_mask": torch.from_numpy(initial_loss_mask),
        "loss_mask": torch.from_numpy(initial_loss_mask if cluttered and loss_region == "official" else zero_mask),
        "fx": torch.tensor(K[0, 0], dtype=torch.float32),
        "fy": torch.tensor(K[1, 1], dtype=torch.float32),
        "cx": torch.tensor(K[0, 2], dtype=torch.float32),
        "cy": torch.tensor(K[1, 2], dtype=torch.float32),
    }


def validation_scenes(root, fraction: float, seed: int = 0) -> list[int]:
    """Training scenes held out for validation.

    Each training scene draws one number in [0, 1) from (``seed``, its scene id) and is held out
    when it is below ``fraction``. The rule looks at every scene on its own, so a dataset that
    grows (``generate_dataset.py --index-only`` while generating, then the full index) keeps its
    validation scenes validation scenes and its training scenes training scenes: nothing the model
    was trained on ever moves into validation. Where no scene falls below ``fraction`` (tiny
    datasets), the scene with the smallest number is held out, if there are at least two.
    """
    if not 0.0 <= fraction < 1.0:
        raise ValueError(f"val_fraction must be in [0, 1), got {fraction}")
    train = sorted(int(i) for i in read_metadata(root)["train"])
    if fraction == 0.0 or len(train) < 2:
        return []
    draws = {i: float(np.random.default_rng([seed, 7, i]).random()) for i in train}
    held = [i for i in train if draws[i] < fraction]
    return held or [min(train, key=draws.get)]


def random_crop(maps: dict, K: np.ndarray, size: tuple[int, int], rng: np.random.Generator,
                mask_prob: float = MASK_CROP_PROB) -> tuple[dict, np.ndarray]:
    """A (width, height) window of every map; centred on a random mask pixel with probability
    ``mask_prob`` (uniform otherwise); the principal point moves with the window."""
    h, w = maps["depth"].shape
    cw, ch = size
    if cw > w or ch > h:
        raise ValueError(f"crop {cw}×{ch} is larger than the image {w}×{h}")
    ys, xs = np.nonzero(maps["mask"])
    if len(ys) and rng.random() < mask_prob:
        k = rng.integers(len(ys))
        x0, y0 = int(xs[k]) - cw // 2, int(ys[k]) - ch // 2
    else:
        x0, y0 = int(rng.integers(0, w - cw + 1)), int(rng.integers(0, h - ch + 1))
    x0, y0 = min(max(x0, 0), w - cw), min(max(y0, 0), h - ch)
    K = K.copy()
    K[0, 2] -= x0
    K[1, 2] -= y0
    return {k: np.ascontiguousarray(v[y0:y0 + ch, x0:x0 + cw]) for k, v in maps.items()}, K


class TransCGDataset(Dataset):
    """Samples of a TransCG-layout dataset, preprocessed for DFNet.

    Args:
        root: dataset folder.  split: ``"train"``, ``"val"`` or ``"test"`` (see the module docstring).
        cameras: camera numbers to include (1 = D435, 2 = L515).
        scene_types: ``None`` for all, or a subset of ``("isolated", "cluttered")``.
        image_size: working (width, height), default 320×240.
        depth_min, depth_max: valid depth range in metres; outside it depth becomes 0.
        augment: an :class:`Augmentation`, ``False`` for none, or ``None`` for the default
            augmentation on the train split only.
        seed: augmentation seed; sample ``i`` of epoch ``e`` is augmented with the same random
            numbers in every run (call :meth:`set_epoch` to vary them across epochs).
        val_fraction: share of the training scenes held out as the ``"val"`` split (0: none).
        crop_size: (width, height) random window cut after augmentation, or None for the whole
            image; both multiples of 16.
        cache_dir: folder of decoded, resized samples (filled on first use or by
            :meth:`prepare_cache`); None reads the PNGs every time.
        loss_region: the pixels of ``loss_mask``, one of :data:`LOSS_REGIONS`.
        mask_crop_prob: share of the crops centred on a transparent pixel (the rest uniform).
        with_plane: also return the table plane fitted to the (augmented, range-clipped) raw depth
            of the whole image before the crop (:func:`transcg.table_plane.fit_table_plane`), as
            ``plane`` (4,) float32 ``[n, d]`` and ``plane_ok`` () bool, for a height target.

    Each item is a dict of tensors: ``rgb`` (3, H, W) float32 in [0, 1]; ``depth``, ``depth_gt``
    (H, W) float32 metres (0 = invalid); ``depth_gt_mask`` (H, W) bool transparent mask;
    ``scene_mask`` () bool, True for cluttered scenes; ``zero_mask`` (H, W) bool valid ground truth;
    ``initial_loss_mask`` = mask ∩ valid; ``loss_mask`` (the loss's pixels); ``fx, fy, cx, cy``
    () float32 intrinsics at the working size (of the crop); ``plane``, ``plane_ok`` with ``with_plane``.
    """

    def __init__(self, root, split: str = "train", cameras=(1, 2), scene_types=None,
                 image_size: tuple[int, int] = (320, 240), depth_min: float = 0.3, depth_max: float = 1.5,
                 augment: Augmentation | bool | None = None, seed: int = 0, val_fraction: float = 0.0,
                 crop_size: tuple[int, int] | None = None, cache_dir=None, loss_region: str = "official",
                 mask_crop_prob: float = MASK_CROP_PROB, with_plane: bool = False):
        if split not in DATA_SPLITS:
            raise ValueError(f"split must be one of {DATA_SPLITS}, got {split!r}")
        if not 0 <= depth_min < depth_max:
            raise ValueError(f"need 0 <= depth_min < depth_max, got {depth_min}, {depth_max}")
        if crop_size is not None and (len(crop_size) != 2 or min(crop_size) < 16 or any(c % 16 for c in crop_size)):
            raise ValueError(f"crop_size must be (width, height), multiples of 16, got {crop_size}")
        if split == "val" and val_fraction <= 0:
            raise ValueError("split='val' needs val_fraction > 0")
        check_loss_region(loss_region)
        if not 0.0 <= mask_crop_prob <= 1.0:
            raise ValueError(f"mask_crop_prob must be a probability, got {mask_crop_prob}")
        self.root, self.split, self.loss_region = root, split, loss_region
        self.mask_crop_prob, self.with_plane = float(mask_crop_prob), bool(with_plane)
        self.image_size = (int(image_size[0]), int(image_size[1]))
        self.depth_min, self.depth_max = float(depth_min), float(depth_max)
        self.crop_size = None if crop_size is None else (int(crop_size[0]), int(crop_size[1]))
        self.cache_dir = None if cache_dir is None else Path(cache_dir)
        held = set(validation_scenes(root, val_fraction)) if split != "test" else set()
        index = sample_index(root, "test" if split == "test" else "train", tuple(cameras), scene_types)
        self.samples = [s for s in index if (s[0] in held) == (split == "val")]
        native = native_image_size(root)
        self.K = {c: scale_intrinsics(read_intrinsics(root, c), native, self.image_size) for c in set(cameras)}
        if augment is None:
            augment = Augmentation() if split == "train" else False
        self.augmentation = augment if isinstance(augment, Augmentation) else (Augmentation() if augment else None)
        self.seed, self.epoch = int(seed), 0

    def set_epoch(self, epoch: int) -> None:
        """Use the augmentation random numbers of ``epoch`` from now on."""
        self.epoch = int(epoch)

    def __len__(self) -> int:
        return len(self.samples)

    def __getitem__(self, i: int) -> dict:
        scene_id, pid, camera, scene_type = self.samples[i]
        maps, K = self._maps(i), self.K[camera]
        rng = np.random.default_rng([self.seed, self.epoch, i])
        if self.augmentation is not None:
            maps, K = augment(maps, K, rng, self.augmentation)
        plane = self._plane(maps["depth"], K) if self.with_plane else None
        if self.crop_size is not None:  # the plane is in the camera frame: a crop leaves it as it is
            maps, K = random_crop(maps, K, self.crop_size, rng, self.mask_crop_prob)
        sample = to_sample_dict(maps["rgb"], maps["depth"], maps["depth_gt"], maps["mask"], K,
                                scene_type == "cluttered", self.depth_min, self.depth_max, self.loss_region)
        if plane is not None:
            sample["plane"] = torch.from_numpy(plane.as_array())
            sample["plane_ok"] = torch.tensor(plane.ok)
        return sample

    def _plane(self, depth: np.ndarray, K: np.ndarray):
        """The table plane of the network's input depth (range-clipped, as ``to_sample_dict`` does)."""
        clipped = np.where((depth >= self.depth_min) & (depth <= self.depth_max), depth, 0.0)
        return fit_table_plane(clipped, K)

    def _maps(self, i: int) -> dict:
        """Sample ``i``'s rgb, depth, depth_gt and mask at the working size (from the cache if set)."""
        path = self._cache_path(i)
        if path is not None and path.is_file():
            with np.load(path) as cached:
                return {k: cached[k] for k in ("rgb", "depth", "depth_gt", "mask")}
        scene_id, pid, camera, _ = self.samples[i]
        s = read_sample(self.root, scene_id, pid, camera, with_normals=False, with_poses=False)
        size = self.image_size
        maps = {
            "rgb": cv2.resize(s.rgb, size, interpolation=cv2.INTER_NEAREST),
            "depth": cv2.resize(s.depth_m, size, interpolation=cv2.INTER_NEAREST),
            "depth_gt": cv2.resize(s.depth_gt_m, size, interpolation=cv2.INTER_NEAREST),
            "mask": cv2.resize(s.mask.astype(np.uint8), size, interpolation=cv2.INTER_NEAREST) > 0,
        }
        if path is not None:
            with atomic_path(path, suffix=".npz") as tmp:
                np.savez(tmp, **maps)
        return maps

    def _cache_path(self, i: int) -> Path | None:
        if self.cache_dir is None:
            return None
        scene_id, pid, camera, _ = self.samples[i]
        w, h = self.image_size
        return self.cache_dir / f"{w}x{h}" / f"scene{scene_id}" / f"{pid}-{camera}.npz"

    def prepare_cache(self, progress: bool = True) -> int:
        """Decode and resize every sample into ``cache_dir`` now (resumable); returns the count."""
        from tqdm import tqdm

        if self.cache_dir is None:
            raise ValueError("prepare_cache needs a cache_dir")
        for i in tqdm(range(len(self)), desc=f"cache {self.split}", disable=not progress, leave=False):
            path = self._cache_path(i)
            if not path.is_file():
                self._maps(i)
        return len(self)


class DatasetUnion(ConcatDataset):
    """Several :class:`TransCGDataset` as one (datasets generated with different seeds);
    :meth:`set_epoch` reaches every part."""

    def set_epoch(self, epoch: int) -> None:
        """Use the augmentation random numbers of ``epoch`` in every part."""
        for part in self.datasets:
            part.set_epoch(epoch)
