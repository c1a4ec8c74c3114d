"""The convolutional VAE of the thesis (Figure 3.17) and a compact CPU variant, plus the ELBO loss.

Two presets live in :data:`VAE_PRESETS`:

* ``"paper"`` -- exactly Figure 3.17 of the thesis: 64x64x3 input; encoder
  Conv(64, 4, s2) -> Conv(128, 4, s2) -> Conv(512, 4, s2) -> Flatten -> Dense(1024) (34,738,880 parameters),
  latent 1024 (two ``Linear(1024, 1024)`` heads for mean and log-variance), decoder Dense(8*8*512) -> Reshape ->
  ConvT(256) -> ConvT(64) -> ConvT(3) + sigmoid (35,949,891 parameters). Activations follow alibi-detect's
  examples (the library the thesis used): ReLU after every encoder conv and every decoder conv except the last
  (sigmoid); no activation after the decoder's first dense layer. The figure does not show whether the encoder's
  Dense(1024) has one; we put a ReLU there (``hidden_activation=True``) since two linear maps in a row (Dense(1024)
  then the heads) would collapse into one. The thesis's Keras flatten is HWC, ours CHW: this permutes the dense
  weights and changes nothing else.
* ``"compact"`` -- ours, for CPU training: same 64x64 input (so the thesis's patching is unchanged), channels
  32-64-128-128 with a fourth stride-2 conv down to 4x4, hidden 256, latent 64; about 1.5 M parameters (6 MB
  float32). Why: it trains in well under an hour on one or two CPU cores, the checkpoint is small enough to ship, and
  a 64-d bottleneck is narrow enough that the background's colour, gradient and coarse wave structure are
  reconstructed but a few-pixel object is not -- which is what makes the reconstruction error an object detector.

The loss is alibi-detect's ELBO: ``-mean_batch(sum_pixels log N(x; x_hat, scale^2))`` with a fixed
``likelihood_scale`` (0.05) plus ``beta * KL``, the KL averaged over the batch *and* the latent dimensions.
"""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass, replace
from typing import Optional, Tuple

import torch
from torch import Tensor, nn

from ..registry import Registry

__all__ = ["VAEConfig", "VAE_PRESETS", "get_vae_preset", "ConvVAE", "vae_loss", "kl_divergence"]


@dataclass(frozen=True)
class VAEConfig:
    """Architecture of a :class:`ConvVAE`.

    Args:
        input_size: side of the square input patch in pixels (a multiple of ``2 ** len(enc_channels)``).
        in_channels: image channels (3, RGB).
        enc_channels: output channels of the stride-2 4x4 encoder convs.
        hidden_dim: width of the encoder's dense layer after the flatten.
        latent_dim: size of the latent code (the mean / log-variance heads map hidden_dim -> latent_dim).
        dec_channels: output channels of the stride-2 4x4 decoder transposed convs except the last (which outputs
            ``in_channels``). The decoder starts from ``dec_start_channels`` maps of the encoder's final size.
        dec_start_channels: channels of the reshaped tensor after the decoder's first dense layer.
        hidden_activation: ReLU after the encoder's dense layer.
        beta: weight of the KL term in :func:`vae_loss`.
        likelihood_scale: fixed standard deviation of the Gaussian likelihood (alibi-detect's ``sim``).
    """

    input_size: int = 64
    in_channels: int = 3
    enc_channels: Tuple[int, ...] = (64, 128, 512)
    hidden_dim: int = 1024
    latent_dim: int = 1024
    dec_channels: Tuple[int, ...] = (256, 64)
    dec_start_channels: int = 512
    hidden_activation: bool = True
    beta: float = 1.0
    likelihood_scale: float = 0.05

    def __post_init__(self) -> None:
        depth = len(self.enc_channels)
        if depth < 1:
            raise ValueError(f"enc_channels: expected at least one conv, got {self.enc_channels}")
        if len(self.dec_channels) != depth - 1:
            raise ValueError(
                f"dec_channels: expected {depth - 1} values (one fewer than enc_channels), got {self.dec_channels}"
            )
        if self.input_size <= 0 or self.input_size % (2**depth):
            raise ValueError(f"input_size: expected a positive multiple of {2 ** depth}, got {self.input_size}")
        for name in ("hidden_dim", "latent_dim", "dec_start_channels", "in_channels"):
            if int(getattr(self, name)) <= 0:
                raise ValueError(f"{name}: expected a positive int, got {getattr(self, name)}")
        if not self.likelihood_scale > 0:
            raise ValueError(f"likelihood_scale: expected a float > 0, got {self.likelihood_scale}")
        if not self.beta >= 0:
            raise ValueError(f"beta: expected a float >= 0, got {self.beta}")

    @property
    def bottleneck_size(self) -> int:
        """Side of the encoder's last feature map (input_size / 2 ** depth)."""
        return self.input_size // (2 ** len(self.enc_channels))

    def to_dict(self) -> dict:
        d = asdict(self)
        d["enc_channels"] = list(self.enc_channels)
        d["dec_channels"] = list(self.dec_channels)
        return d

    @classmethod
    def from_dict(cls, d: dict) -> "VAEConfig":
        d = dict(d)
        d["enc_channels"] = tuple(d["enc_channels"])
        d["dec_channels"] = tuple(d["dec_channels"])
        return cls(**d)


VAE_PRESETS: Registry = Registry("vae preset", arg="preset", items={
    "paper": VAEConfig(),
    "compact": VAEConfig(
        enc_channels=(32, 64, 128, 128),
        hidden_dim=256,
        latent_dim=64,
        dec_channels=(128, 64, 32),
        dec_start_channels=128,
    ),
})


def get_vae_preset(name: str) -> VAEConfig:
    """The :class:`VAEConfig` registered as ``name`` in :data:`VAE_PRESETS`."""
    return VAE_PRESETS.get(name)


class ConvVAE(nn.Module):
    """Convolutional variational autoencoder on square patches.

    Args:
        preset: name in :data:`VAE_PRESETS` ("paper" = thesis Figure 3.17, "compact").
        **overrides: fields of :class:`VAEConfig` replacing the preset's (e.g. ``latent_dim=128``).

    Attributes:
        encoder (nn.Sequential): convs + flatten + dense to ``hidden_dim`` (heads excluded).
        fc_mu, fc_logvar (nn.Linear): mean and log-variance heads, ``hidden_dim -> latent_dim``.
        decoder (nn.Sequential): dense -> reshape -> transposed convs -> sigmoid.
        config (VAEConfig): the architecture.

    ``forward(x)`` with ``x (Tensor[B, C, S, S])`` in [0, 1] returns ``(x_hat, mu, logvar)`` with
    ``x_hat (Tensor[B, C, S, S])`` in (0, 1) decoded from a reparameterised sample ``z = mu + eps * exp(logvar / 2)``
    (always sampled, as in alibi-detect; use :meth:`reconstruct` with ``sample=False`` for the mean code).
    """

    def __init__(self, preset: str = "paper", **overrides) -> None:
        super().__init__()
        base = get_vae_preset(preset)
        unknown = set(overrides) - set(base.to_dict())
        if unknown:
            raise ValueError(f"overrides: expected fields of VAEConfig, got unknown {sorted(unknown)}")
        cfg = replace(base, **overrides)
        self.preset = preset
        self.config = cfg
        s = cfg.bottleneck_size

        layers = []
        c_in = cfg.in_channels
        for c in cfg.enc_channels:
            layers += [nn.Conv2d(c_in, c, 4, stride=2, padding=1), nn.ReLU(inplace=True)]
            c_in = c
        layers += [nn.Flatten(), nn.Linear(c_in * s * s, cfg.hidden_dim)]
        if cfg.hidden_activation:
            layers.append(nn.ReLU(inplace=True))
        self.encoder = nn.Sequential(*layers)
        self.fc_mu = nn.Linear(cfg.hidden_dim, cfg.latent_dim)
        self.fc_logvar = nn.Linear(cfg.hidden_dim, cfg.latent_dim)

        dec = [nn.Linear(cfg.latent_dim, cfg.dec_start_channels * s * s), nn.Unflatten(1, (cfg.dec_start_channels, s, s))]
        c_in = cfg.dec_start_channels
        for c in cfg.dec_channels:
            dec += [nn.ConvTranspose2d(c_in, c, 4, stride=2, padding=1), nn.ReLU(inplace=True)]
            c_in = c
        dec += [nn.ConvTranspose2d(c_in, cfg.in_channels, 4, stride=2, padding=1), nn.Sigmoid()]
        self.decoder = nn.Sequential(*dec)

    @property
    def input_size(self) -> int:
        return self.config.input_size

    def _check(self, x: Tensor) -> None:
        c, s = self.config.in_channels, self.config.input_size
        if x.ndim != 4 or x.shape[1] != c or x.shape[2] != s or x.shape[3] != s:
            raise ValueError(f"x: expected a Tensor[B, {c}, {s}, {s}], got shape {tuple(x.shape)}")

    def encode(self, x: Tensor) -> Tuple[Tensor, Tensor]:
        """``x (Tensor[B, C, S, S])`` -> ``(mu, logvar)``, each ``Tensor[B, latent_dim]``."""
        self._check(x)
        h = self.encoder(x)
        return self.fc_mu(h), self.fc_logvar(h)

    def decode(self, z: Tensor) -> Tensor:
        """``z (Tensor[B, latent_dim])`` -> ``x_hat (Tensor[B, C, S, S])`` in (0, 1)."""
        return self.decoder(z)

    @staticmethod
    def reparameterize(mu: Tensor, logvar: Tensor, generator: Optional[torch.Generator] = None) -> Tensor:
        """``mu + eps * exp(logvar / 2)``, ``eps`` standard normal from `generator` (None: torch's global RNG)."""
        eps = torch.randn(mu.shape, generator=generator, device=mu.device, dtype=mu.dtype)
        return mu + eps * torch.exp(0.5 * logvar)

    def forward(self, x: Tensor, generator: Optional[torch.Generator] = None) -> Tuple[Tensor, Tensor, Tensor]:
        """``(x_hat, mu, logvar)``; the latent sample is drawn from `generator` (None: torch's global RNG)."""
        mu, logvar = self.encode(x)
        return self.decode(self.reparameterize(mu, logvar, generator)), mu, logvar

    def reconstruct(self, x: Tensor, sample: bool = True) -> Tensor:
        """Reconstruction of ``x`` from a sampled (default) or the mean latent code."""
        mu, logvar = self.encode(x)
        return self.decode(self.reparameterize(mu, logvar) if sample else mu)


def kl_divergence(mu: Tensor, logvar: Tensor) -> Tensor:
    """KL(N(mu, exp(logvar)) || N(0, I)) averaged over batch and latent dims (alibi-detect's convention).

    ``mu, logvar (Tensor[B, L])`` -> scalar ``-0.5 * mean(1 + logvar - mu^2 - exp(logvar))``.
    """
    if mu.numel() == 0:
        return mu.new_zeros(())
    return -0.5 * torch.mean(1.0 + logvar - mu.pow(2) - logvar.exp())


def vae_loss(
    x: Tensor,
    x_hat: Tensor,
    mu: Tensor,
    logvar: Tensor,
    beta: float = 1.0,
    likelihood_scale: float = 0.05,
) -> Tuple[Tensor, Tensor, Tensor]:
    """The ELBO loss of alibi-detect's OutlierVAE (the thesis's library).

    Args:
        x (Tensor[B, C, H, W]): input in [0, 1].
        x_hat (Tensor[B, C, H, W]): reconstruction.
        mu, logvar (Tensor[B, L]): posterior mean and log-variance.
        beta: KL weight.
        likelihood_scale: fixed standard deviation ``s`` of the Gaussian likelihood.

    Returns:
        ``(loss, nll, kl)`` scalars where ``nll = -mean_b sum_pixels log N(x; x_hat, s^2)
        = mean_b sum_pixels [(x - x_hat)^2 / (2 s^2) + log s + log(2 pi) / 2]``, ``kl`` is
        :func:`kl_divergence`, and ``loss = nll + beta * kl``. An empty batch gives zeros.
    """
    if x.shape != x_hat.shape:
        raise ValueError(f"x_hat: expected shape {tuple(x.shape)} (that of x), got {tuple(x_hat.shape)}")
    if not likelihood_scale > 0:
        raise ValueError(f"likelihood_scale: expected a float > 0, got {likelihood_scale}")
    if not beta >= 0:
        raise ValueError(f"beta: expected a float >= 0, got {beta}")
    if x.shape[0] == 0:
        z = x.new_zeros(())
        return z, z, z
    s = float(likelihood_scale)
    d = x[0].numel()
    sq = (x - x_hat).pow(2).flatten(1).sum(1)
    nll = (sq / (2.0 * s * s)).mean() + d * (math.log(s) + 0.5 * math.log(2.0 * math.pi))
    kl = kl_divergence(mu, logvar)
    return nll + beta * kl, nll, kl
