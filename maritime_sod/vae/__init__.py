"""The convolutional VAE anomaly detector and ROI proposal (thesis chapter 3.5, results 4.2).

* :mod:`.model` -- :class:`ConvVAE` ("paper" = thesis Figure 3.17, "compact" for CPUs), :func:`vae_loss` (ELBO).
* :mod:`.patches` -- Table 3.3 input scaling, :func:`patchify` / :func:`unpatchify`, :class:`PatchLayout`.
* :mod:`.scores` -- :func:`feature_score` (per-pixel error "mse" or the glitter-aware "glitter",
  `glitter_aware_error`), :func:`instance_score`, :func:`infer_threshold`.
* :mod:`.thresholds` -- :func:`otsu_threshold`, :func:`triangle_threshold` (OpenCV), :func:`yen_threshold`,
  `frame_quantile_threshold` (per-frame percentile).
* :mod:`.roi` -- max pooling, median / k-NN smoothing, :func:`extract_rois`.
* :mod:`.data` -- inlier / outlier / mixed patch sets from COCO images.
* :mod:`.train` -- :func:`train_vae`, calibration, checkpoints, :func:`load_vae`.
* :mod:`.proposers` -- the :class:`Proposer` protocol, :class:`RoiProposer` (VAE) and :class:`OtsuProposer`.
"""
from .model import ConvVAE, VAE_PRESETS, VAEConfig, get_vae_preset, kl_divergence, vae_loss
from .patches import PatchLayout, patchify, thesis_scaled_size, unpatchify
from .scores import feature_score, glitter_aware_error, infer_threshold, instance_score, squared_error
from .thresholds import frame_quantile_threshold, otsu_threshold, to_uint8, triangle_threshold, yen_threshold
from .roi import extract_rois, knn_smooth, max_pool_heatmap, median_blur, smooth_heatmap
from .data import BackgroundPatchDataset, PatchDataset, build_mixed_set, image_patches, iter_patches
from .train import TrainConfig, calibrate, load_vae, save_checkpoint, train_vae
from .proposers import OtsuProposer, Proposer, RoiProposer

__all__ = [
    "ConvVAE", "VAE_PRESETS", "VAEConfig", "get_vae_preset", "vae_loss", "kl_divergence",
    "patchify", "unpatchify", "PatchLayout", "thesis_scaled_size",
    "feature_score", "instance_score", "infer_threshold", "squared_error", "glitter_aware_error",
    "otsu_threshold", "triangle_threshold", "yen_threshold", "to_uint8", "frame_quantile_threshold",
    "extract_rois", "max_pool_heatmap", "median_blur", "knn_smooth", "smooth_heatmap",
    "BackgroundPatchDataset", "PatchDataset", "build_mixed_set", "image_patches", "iter_patches",
    "TrainConfig", "train_vae", "calibrate", "load_vae", "save_checkpoint",
    "Proposer", "RoiProposer", "OtsuProposer",
]
