"""The single inference path: an image array and a Camera in, metric depth and uncertainties out.

The ROS node, bag replay and the demo all call :meth:`Predictor.predict`; none of them touches the
model or the geometry directly.
"""
from __future__ import annotations

import logging
import sys
import time
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Iterator

from typing import TYPE_CHECKING, Any

import cv2
import numpy as np

from ..geometry.camera import Camera
from .resolution import InferenceHeight, ResolutionBand, network_size

if TYPE_CHECKING:  # torch loads only where a model runs in it or a graph is exported: a cached graph needs neither
    from ..model import GVDepthModel

#: Image encodings :meth:`Predictor.predict` accepts (sensor_msgs/Image names). 16-bit mono is scaled
#: by 1/65535; cameras that put 12 bits in a 16-bit container should be rescaled by the caller.
SUPPORTED_ENCODINGS = ("rgb8", "bgr8", "mono8", "mono16")
#: ``onnxruntime-int8``: the decoder and cue UNets in INT8, the encoder in fp32, from the calibration kept beside the
#: checkpoint (quantize.py; docs/results/speed.md for what it costs and saves)
BACKENDS = ("torch", "onnxruntime", "onnxruntime-int8")
ONNX_BACKENDS = ("onnxruntime", "onnxruntime-int8")
#: Maps resampled back to the input resolution, in this order (the graph's outputs: model/graph.py).
PREDICTION_MAPS = ("depth", "depth_focal", "depth_vertical", "sigma_focal", "sigma_vertical")
DEPTH_MAPS = ("depth", "depth_focal", "depth_vertical")
MAX_IMAGE_PIXELS = 8192 * 8192

_log = logging.getLogger("gvdepth.predictor")


#: GIL switch interval (s) for processes where inference runs beside other busy Python threads.
RESPONSIVE_SWITCH_INTERVAL_S = 1e-4


@contextmanager
def responsive_gil(interval_s: float = RESPONSIVE_SWITCH_INTERVAL_S) -> Iterator[None]:
    """Shorten the GIL switch interval while inside, then restore it.

    predict() drops the GIL in onnxruntime and cv2 and needs it back after each call; with Python's
    default 5 ms interval it waits that long behind any busy thread (a scorer, a publisher) every time.
    Measured on the 2-core machine: a busy numpy thread beside predict() took it from 54 to 110 ms at the
    default, to 56-68 ms at 0.5 ms and to 56 ms at 0.1 ms.
    """
    previous = sys.getswitchinterval()
    sys.setswitchinterval(interval_s)
    try:
        yield
    finally:
        sys.setswitchinterval(previous)


def limit_blas_threads(threads: int = 1) -> None:
    """Cap numpy's BLAS thread pool (process-wide).

    OpenBLAS starts a thread per core for any large matmul, including the [N, 3] @ [3, 3] of a LiDAR
    transform or a back-projection; beside an inference thread those threads spin for the same cores.
    Measured on the 2-core machine during replay: a 125k-point transform took 32 ms (16 ms of it CPU) with
    the default pool and 1.9 ms with one thread. Inference has its own pools (``threads``), so numpy's
    small products gain nothing from more.
    """
    try:
        from threadpoolctl import threadpool_limits
    except ImportError:  # a ROS install without python3-threadpoolctl: keep numpy's default
        return
    threadpool_limits(limits=int(threads), user_api="blas")


def usable_backend(backend: str, checkpoint: str | Path | None, warn: Callable[[str], None] | None = None) -> str:
    """``backend``, except that ``onnxruntime-int8`` becomes ``onnxruntime`` (said through ``warn``) for a checkpoint
    without a calibration of its own (a model trained here and not yet ``gvdepth quantize``-d), so that the node's INT8
    default runs any checkpoint; the Predictor itself refuses instead."""
    if backend != "onnxruntime-int8" or checkpoint is None:
        return backend
    from .quantize import CalibrationError, read_calibration

    try:
        read_calibration(checkpoint)
    except CalibrationError as err:
        (warn or _log.warning)(f"{err}; running onnxruntime (fp32) meanwhile")
        return "onnxruntime"
    return backend


class InputError(ValueError):
    """An image or camera the predictor cannot work with; the message says why."""


def _map_accessors(name: str):
    """Getter and setter of one full-resolution map (a setter, so that a caller can substitute a map)."""
    def substitute(self, value):
        self._full[name] = value
        if name.startswith("sigma_"):
            self._sigma = None  # the fused Σ is kept, and derives from the cues' Σ
    return (lambda self: self.map(name)), substitute


def fused_sigma(sigma_focal: np.ndarray, sigma_vertical: np.ndarray) -> np.ndarray:
    """Σ of the fused depth, ``Σ_F Σ_Y / (Σ_F + Σ_Y)``: the fusion's own weighting (each cue weighted by the
    other's Σ) read as combining two independent estimates, so it lies below either cue's. Where one cue is
    missing (NaN: a single-cue model), the other's Σ."""
    with np.errstate(invalid="ignore", divide="ignore"):
        both = sigma_focal * sigma_vertical / (sigma_focal + sigma_vertical)
    return np.where(np.isnan(sigma_focal), sigma_vertical, np.where(np.isnan(sigma_vertical), sigma_focal, both))


class Prediction:
    """float32 H x W maps at the input resolution; depth in metres, NaN where invalid. Σ in metres.

    The maps are resampled from the network's resolution on first access and then kept, so that a caller
    pays only for the maps it reads, in the thread that reads them: the node publishes ``depth`` before
    it touches the rest, and replay resamples on its scoring thread.
    """

    __slots__ = ("camera", "inference_ms", "network_camera", "_low", "_full", "_sigma")

    def __init__(self, low_res: dict[str, np.ndarray], camera: Camera, network_camera: Camera, inference_ms: float):
        self.camera, self.network_camera, self.inference_ms = camera, network_camera, inference_ms
        self._low, self._full, self._sigma = low_res, {}, None

    def map(self, name: str) -> np.ndarray:
        """One of :data:`PREDICTION_MAPS` at the input resolution."""
        full = self._full.get(name)
        if full is None:
            low = self._low[name]
            full = low if self.network_camera is self.camera else cv2.resize(
                low, (self.camera.width, self.camera.height), interpolation=cv2.INTER_LINEAR)
            self._full[name] = full
        return full

    @property
    def resampled_maps(self) -> tuple[str, ...]:
        """The maps resampled (or substituted) so far, in the order it happened."""
        return tuple(self._full)

    def network_map(self, name: str) -> np.ndarray:
        """One of :data:`PREDICTION_MAPS` at the network's resolution (``network_camera``)."""
        return self._low[name]

    @property
    def sigma(self) -> np.ndarray:
        """Σ of the fused depth (m), from the cues' Σ by :func:`fused_sigma` (or the filter's, see :meth:`filtered`);
        computed once (the node's depth and points gates both read it: it was 9% of the node's CPU at 10 Hz
        computed twice)."""
        if self._sigma is None:
            self._sigma = self.map("sigma") if "sigma" in self._low else fused_sigma(self.sigma_focal, self.sigma_vertical)
        return self._sigma

    def network_sigma(self) -> np.ndarray:
        """Σ of the fused depth at the network's resolution."""
        low = self._low
        return low["sigma"] if "sigma" in low else fused_sigma(low["sigma_focal"], low["sigma_vertical"])

    def filtered(self, depth: np.ndarray, sigma: np.ndarray) -> "Prediction":
        """This prediction with the fused depth and its Σ replaced by ``depth`` and ``sigma`` (network resolution):
        what the temporal filter publishes. The cues (``depth_focal``, ``depth_vertical`` and their Σ) stay the
        frame's own."""
        if depth.shape != self._low["depth"].shape or sigma.shape != depth.shape:
            raise ValueError(f"filtered maps {depth.shape} / {sigma.shape} are not the network's {self._low['depth'].shape}")
        return Prediction({**self._low, "depth": depth, "sigma": sigma}, self.camera, self.network_camera,
                          self.inference_ms)

    @property
    def relative_uncertainty(self) -> np.ndarray:
        """σ/D of the fused depth: the value the uncertainty gates compare (NaN where there is no depth)."""
        return self.sigma / self.depth

    def gated_depth(self, max_relative_uncertainty: float) -> np.ndarray:
        """The fused depth with NaN where σ/D exceeds ``max_relative_uncertainty`` (0 or less: ungated; resolve
        a setting of -1 with :func:`gvdepth_core.inference.gate.applied_gate` first)."""
        if max_relative_uncertainty <= 0:
            return self.depth
        with np.errstate(invalid="ignore"):
            return np.where(self.relative_uncertainty <= max_relative_uncertainty, self.depth, np.float32(np.nan))

    def network_gated_depth(self, max_relative_uncertainty: float) -> np.ndarray:
        """The fused depth at the network's resolution (``network_camera``), NaN where σ/D exceeds
        ``max_relative_uncertainty`` (0 or less: ungated): what the obstacle scan reads, without resampling."""
        depth = self._low["depth"]
        if max_relative_uncertainty <= 0:
            return depth
        with np.errstate(invalid="ignore", divide="ignore"):
            relative = self.network_sigma() / depth
            return np.where(relative <= max_relative_uncertainty, depth, np.float32(np.nan))

    depth = property(*_map_accessors("depth"))
    depth_focal = property(*_map_accessors("depth_focal"))
    depth_vertical = property(*_map_accessors("depth_vertical"))
    sigma_focal = property(*_map_accessors("sigma_focal"))
    sigma_vertical = property(*_map_accessors("sigma_vertical"))


def check_image(image: np.ndarray, encoding: str) -> None:
    """Raise :class:`InputError` unless ``image`` is a valid array for ``encoding``."""
    if encoding not in SUPPORTED_ENCODINGS:
        raise InputError(f"unsupported encoding {encoding!r}; supported: {', '.join(SUPPORTED_ENCODINGS)}")
    want_dtype = np.uint16 if encoding == "mono16" else np.uint8
    channels = 3 if encoding in ("rgb8", "bgr8") else 1
    if image.dtype != want_dtype:
        raise InputError(f"{encoding} image must be {np.dtype(want_dtype).name}, got {image.dtype}")
    if channels == 3 and (image.ndim != 3 or image.shape[2] != 3):
        raise InputError(f"{encoding} image must be H x W x 3, got shape {image.shape}")
    if channels == 1 and not (image.ndim == 2 or (image.ndim == 3 and image.shape[2] == 1)):
        raise InputError(f"{encoding} image must be H x W, got shape {image.shape}")
    if image.shape[0] < 2 or image.shape[1] < 2 or image.shape[0] * image.shape[1] > MAX_IMAGE_PIXELS:
        raise InputError(f"image size {image.shape[1]}x{image.shape[0]} is outside 2x2 .. {MAX_IMAGE_PIXELS} pixels")


def image_to_rgb(image: np.ndarray, encoding: str) -> np.ndarray:
    """An H x W (x C) array in ``encoding`` -> float32 RGB H x W x 3 in [0, 1]."""
    image = np.asarray(image)
    check_image(image, encoding)
    scale = np.float32(1.0 / (65535.0 if encoding == "mono16" else 255.0))
    if encoding == "bgr8":
        image = image[..., ::-1]
    elif encoding in ("mono8", "mono16"):
        image = np.repeat(image.reshape(image.shape[0], image.shape[1], 1), 3, axis=2)
    return np.multiply(image, scale, dtype=np.float32)


def image_to_rgb8(image: np.ndarray, encoding: str) -> np.ndarray:
    """An H x W (x C) array in ``encoding`` -> uint8 RGB H x W x 3 (16-bit keeps its high byte), for
    previews, coloured points and samples. Expects an array ``predict`` accepted (no size check here, so that
    strided views of it work too)."""
    if encoding == "rgb8":
        return image
    if encoding == "bgr8":
        return image[..., ::-1]
    mono = (image >> 8).astype(np.uint8) if image.dtype == np.uint16 else image
    return np.repeat(mono.reshape(mono.shape[0], mono.shape[1], 1), 3, axis=2)


class Predictor:
    """Runs a GVDepth model on single frames.

    ``model``: a :class:`GVDepthModel` or a checkpoint path. ``backend``: ``torch``, ``onnxruntime`` (the model is
    exported once, with the camera as a graph input, and cached) or ``onnxruntime-int8`` (that graph quantized from
    the checkpoint's INT8 calibration, which must lie beside it: a checkpoint path only, CPU only). ``inference_height``
    (:class:`~gvdepth_core.inference.resolution.InferenceHeight`: -1, the default, the height the checkpoint's resolution
    band recommends; 0 native size; else rows): resize the image to it (width keeps the aspect ratio), with the
    intrinsics mapped exactly, and resample the outputs back.
    A height outside the band the model was trained on works, but is said once: a log warning and
    :attr:`out_of_band` (``warn`` says it; the default is a ``logging`` warning). ``threads`` sets the
    intra-op threads.
    """

    def __init__(self, model: GVDepthModel | str | Path, *, backend: str = "torch", device: str = "cpu",
                 threads: int | None = 1, inference_height: InferenceHeight | int | str = InferenceHeight.MODEL,
                 max_depth_m: float = 80.0,
                 warn: Callable[[str], None] | None = None):
        if backend not in BACKENDS:
            raise ValueError(f"backend must be one of {BACKENDS}, got {backend!r}")
        if device not in ("cpu", "cuda"):
            raise ValueError(f"device must be cpu or cuda, got {device!r}")
        if backend == "onnxruntime-int8" and (device != "cpu" or not isinstance(model, (str, Path))):
            raise ValueError("backend onnxruntime-int8 runs on the CPU from a checkpoint path (its INT8 calibration "
                             f"lies beside the file); got device={device!r} and a {type(model).__name__}")
        if device == "cuda":
            import torch

            if not torch.cuda.is_available():
                raise RuntimeError("device=cuda was asked for, but torch sees no CUDA device")
        #: the requested height (resolved per image by :meth:`inference_camera`)
        self.inference_height = InferenceHeight.parse(inference_height)
        self.backend, self.device = backend, device
        #: set (once) when the network first runs at a height outside the model's training band
        self.out_of_band: str | None = None
        self._warn = warn or _log.warning
        self.max_depth_m = float(max_depth_m)
        self.threads = threads
        self._layout_prior: Any = None
        self._layout_prior_data: dict | None = None
        self.model: GVDepthModel | None = None
        self._graph = None
        self._session = None
        #: the INT8 calibration record (backend onnxruntime-int8), read and checked before anything loads
        self.calibration: dict | None = None
        self._variant: tuple = ()
        if backend == "onnxruntime-int8":
            from ..fleet import file_digest
            from .quantize import calibration_path, read_calibration

            self.calibration = read_calibration(model)
            self._variant = ("int8", file_digest([calibration_path(model)]))
        cached = None
        if backend in ONNX_BACKENDS and device == "cpu" and isinstance(model, (str, Path)):
            from .export import cached_checkpoint_graph

            # no torch, once exported
            cached = cached_checkpoint_graph(model, self.max_depth_m, self._make_session, variant=self._variant)
        if cached is not None:
            self._session, facts = cached
            band = facts.get("resolution")
            self.band = ResolutionBand(tuple(band["train_heights"]), band["inference_height"], band["source"]) \
                if band else None
            self.recommended_gate = facts.get("recommended_gate")
            self._layout_prior_data = facts.get("layout_prior")
        else:
            self._load(model)
        if threads is not None:
            limit_blas_threads(1)

    def _load(self, model: "GVDepthModel | str | Path") -> None:
        """The model in torch: run there, or exported once (and cached by the checkpoint's bytes) for onnxruntime."""
        import torch

        from .checkpoint import load_checkpoint
        from ..model.graph import PredictionGraph

        path = model if isinstance(model, (str, Path)) else None
        self.model = load_checkpoint(model) if path is not None else model.eval()
        #: the model's resolution band (None for a model that records none)
        self.band = self.model.resolution
        #: the σ/D gate the model recommends (None: none); gate.applied_gate resolves the settings' -1 to it
        self.recommended_gate = getattr(self.model, "recommended_gate", None)
        self._layout_prior = getattr(self.model, "layout_prior", None)
        if self.threads is not None:
            torch.set_num_threads(int(self.threads))
        self.model.to(self.device)
        self._graph = PredictionGraph(self.model, self.max_depth_m).to(self.device).eval()
        if self.backend not in ONNX_BACKENDS:
            return
        from .export import cached_graph, keep_checkpoint_graph
        from .quantize import quantized_predictor_graph

        if path is not None and self.device == "cpu":  # kept by the file's bytes, with the facts a later start needs
            graph = quantized_predictor_graph(self.model.cpu(), self.max_depth_m, self.calibration)
            keep_checkpoint_graph(path, self.max_depth_m, graph, self.model, variant=self._variant)
        else:  # a model in memory: kept by its weights
            graph = cached_graph(self._graph.cpu(), ("maps",), lambda data: data)
        self._session = self._make_session(graph)

    @property
    def layout_prior(self):
        """The layout prior of the model's real training frames, the baseline of the region tables (None: none)."""
        if self._layout_prior is None and self._layout_prior_data:
            from .layout_prior import LayoutPrior

            self._layout_prior = LayoutPrior.from_dict(self._layout_prior_data)
        return self._layout_prior

    @layout_prior.setter
    def layout_prior(self, prior) -> None:
        self._layout_prior, self._layout_prior_data = prior, None

    @property
    def uses_torch(self) -> bool:
        """Whether this predictor loaded the model in torch (False: a cached graph, torch never imported for it)."""
        return self.model is not None

    def _make_session(self, graph: bytes):
        import onnxruntime as ort

        options = ort.SessionOptions()
        if self.threads is not None:
            options.intra_op_num_threads = int(self.threads)
            options.inter_op_num_threads = 1
        import os
        if os.environ.get("GVDEPTH_NOSPIN"):
            options.add_session_config_entry("session.intra_op.allow_spinning", "0")
        providers = ["CUDAExecutionProvider", "CPUExecutionProvider"] if self.device == "cuda" else ["CPUExecutionProvider"]
        return ort.InferenceSession(graph, options, providers=providers)

    # ---------------------------------------------------------------------------------------------
    def inference_camera(self, camera: Camera) -> Camera:
        """The camera of the image the network actually sees."""
        rows = self.inference_height.rows(self.band, camera.height)
        net = camera if rows == camera.height else camera.resize(network_size(rows, camera.height, camera.width)[1], rows)
        if self.out_of_band is None and self.band is not None and not self.band.contains(net.height):
            lo, hi = self.band.train_heights
            self.out_of_band = (f"inference at {net.height} rows is outside the model's training band {lo}-{hi} rows "
                                f"(it recommends {self.band.inference_height}); expect larger errors")
            self._warn(self.out_of_band)
        return net

    def run_network(self, rgb: np.ndarray, camera: Camera) -> np.ndarray:
        """:class:`PredictionGraph`'s maps (5 x H x W float32, masked) for an RGB float image already at the
        camera's size."""
        image = np.ascontiguousarray(rgb.transpose(2, 0, 1)[None])
        if self._session is not None:
            cam = np.array([[camera.fx, camera.fy, camera.cx, camera.cy, camera.height_m, camera.pitch_rad]], np.float32)
            return self._session.run(None, {"image": image, "camera": cam})[0][0]
        import torch

        with torch.inference_mode():
            return self._graph(torch.from_numpy(image).to(self.device),
                               camera.tensor()[None].to(self.device))[0].float().cpu().numpy()

    def predict(self, image: np.ndarray, camera: Camera, encoding: str = "rgb8") -> Prediction:
        """Depth and per-cue uncertainties for one image (see :data:`SUPPORTED_ENCODINGS`)."""
        check_image(image, encoding)
        if (image.shape[1], image.shape[0]) != (camera.width, camera.height):
            raise InputError(f"image is {image.shape[1]}x{image.shape[0]} but the camera is {camera.width}x{camera.height}")
        start = time.perf_counter()
        net_camera = self.inference_camera(camera)
        if net_camera is not camera:
            # resize the integer image: a quarter of the pixels to convert to float afterwards
            image = cv2.resize(np.ascontiguousarray(image), (net_camera.width, net_camera.height),
                               interpolation=cv2.INTER_AREA)
        maps = self.run_network(image_to_rgb(image, encoding), net_camera)
        elapsed_ms = (time.perf_counter() - start) * 1000.0
        return Prediction(dict(zip(PREDICTION_MAPS, maps)), camera, net_camera, elapsed_ms)


@dataclass(frozen=True)
class PredictorSpec:
    """How to build a :class:`Predictor`, as plain values: what a fleet ships to each worker, which then loads
    the model once. ``checkpoint`` None: the bundled model, else an untrained ``backbone`` (seeded, so that
    every worker builds the same one)."""

    checkpoint: str | None = None
    backbone: str = "tf_efficientnet_lite0"
    backend: str = "onnxruntime"
    threads: int | None = 1
    inference_height: int = InferenceHeight.MODEL  # an :class:`~gvdepth_core.inference.resolution.InferenceHeight` value
    max_depth_m: float = 80.0

    def resolved_checkpoint(self) -> str | None:
        from .checkpoint import bundled_checkpoint

        found = self.checkpoint or bundled_checkpoint()
        return str(found) if found else None

    def load_model(self, warn: Callable[[str], None] | None = None) -> "GVDepthModel":
        import torch

        from .checkpoint import load_checkpoint

        checkpoint = self.resolved_checkpoint()
        if checkpoint:
            return load_checkpoint(checkpoint)
        from ..model import build_model

        if warn:
            warn(f"no checkpoint given and none bundled: using an untrained {self.backbone} model "
                 f"(ImageNet encoder where available)")
        torch.manual_seed(0)
        from ..model.encoders import LITE_IMAGENET

        return build_model(backbone=self.backbone,
                           encoder_weights="imagenet" if self.backbone in LITE_IMAGENET else None)

    def build(self, warn: Callable[[str], None] | None = None) -> "Predictor":
        checkpoint = self.resolved_checkpoint()
        backend = usable_backend(self.backend, checkpoint, warn)
        # a path, where there is one, lets an ONNX backend start from the cached graph without torch
        model = checkpoint if checkpoint and backend in ONNX_BACKENDS else self.load_model(warn)
        return Predictor(model, backend=backend, threads=self.threads,
                         inference_height=self.inference_height, max_depth_m=self.max_depth_m)

    def identity(self) -> dict:
        """What changes the predictions (the checkpoint's bytes and the settings; not the thread count)."""
        from ..fleet import file_digest

        checkpoint = self.resolved_checkpoint()
        return {"model": file_digest([Path(checkpoint)]) if checkpoint else f"untrained {self.backbone} seed 0",
                "backend": self.backend, "inference_height": InferenceHeight.parse(self.inference_height).value,
                "max_depth_m": self.max_depth_m}
