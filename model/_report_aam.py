"""Quality report of an appearance model: variance curves, mean face, modes, reconstruction errors."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ._pca import cumulative_dims
from ._report import Report, new_figure

__all__ = ["write_aam_report", "mode_images"]

THRESHOLDS = (0.75, 0.90, 0.98)


def _rgb(img: np.ndarray) -> np.ndarray:
    return img[..., ::-1] if img.ndim == 3 else img


def mode_images(model, *, n_modes: int = 5, sigmas=(-3.0, -1.5, 0.0, 1.5, 3.0), size=None):
    """Renders of ``c = k sigma_i e_i`` for the first ``n_modes`` appearance modes.

    Returns
    -------
    images : list of list of (H, W[, 3]) uint8
        ``images[i][j]``: mode ``i`` at ``sigmas[j]`` standard deviations.
    """
    hw = size or (2 * model.frame.height, 2 * model.frame.width)
    out = []
    for i in range(min(n_modes, model.n_params)):
        row = []
        for s in sigmas:
            c = np.zeros(model.n_params)
            c[i] = s * np.sqrt(model.eigenvalues[i])
            row.append(model.render(c, size=hw))
        out.append(row)
    return out


def write_aam_report(model, directory, *, errors=None, title: str = "Appearance model", n_modes: int = 5,
                     sigmas=(-3.0, -1.5, 0.0, 1.5, 3.0)) -> Path:
    """Write the appearance-model report (PNG figures, report.json, index.html).

    Parameters
    ----------
    model : AppearanceModel
    directory : str or Path
    errors : dict, optional
        ``{"shape_rms": (N,), "texture_rms": (N,)}`` per-sample reconstruction errors (e.g.
        :meth:`AppearanceModel.reconstruction_errors` on held-out frames); other keys of 1-D arrays
        are plotted too.
    title : str
    n_modes : int
        Modes shown as images.
    sigmas : sequence of float
        Standard deviations of the mode images (the issue asks for +-3).

    Returns
    -------
    Path
        The ``index.html`` written.
    """
    rep = Report(directory, title)
    curves = {"shape": model.shape_model.variance_ratio, "texture": model.texture_model.variance_ratio,
              "combined": model.variance_ratio}
    dims = {k: cumulative_dims(v, THRESHOLDS) for k, v in curves.items()}
    _add_summary(rep, model, dims)
    _add_variance(rep, curves, dims)
    _add_mean_face_and_modes(rep, model, n_modes=n_modes, sigmas=sigmas)
    if errors:
        _add_errors(rep, errors)
    return rep.write()


def _add_summary(rep, model, dims) -> None:
    """The model's one-line description and its sizes, in the page and report.json."""
    rep.add_text(f"{model!r}")
    rep.add_json("n_params", model.n_params)
    rep.add_json("n_samples", model.n_samples)
    rep.add_json("color", model.color)
    rep.add_json("frame", {"width": model.frame.width, "height": model.frame.height,
                           "n_pixels": model.frame.n_pixels, "n_triangles": model.frame.n_triangles})
    rep.add_json("shape_weight", model.shape_weight)
    rep.add_json("dims_for_variance", {k: {f"{t:.2f}": d for t, d in v.items()} for k, v in dims.items()})


def _add_variance(rep, curves, dims) -> None:
    """The cumulative variance of each PCA, with the modes needed for each of :data:`THRESHOLDS`.

    Parameters
    ----------
    rep : Report
    curves : dict of str to (n,) ndarray
        Variance ratios of the shape, texture and combined PCAs.
    dims : dict of str to dict
        ``cumulative_dims`` of each curve at :data:`THRESHOLDS`.
    """
    rep.add_heading("Variance")
    fig, axes = new_figure(1, 3, figsize=(12, 3.6))
    for ax, (name, vr) in zip(axes, curves.items()):
        cum = np.cumsum(vr)
        k = np.arange(1, cum.size + 1)
        ax.plot(k, cum * 100, "o-", ms=2.5, lw=1.2)
        for t, color in zip(THRESHOLDS, ("tab:green", "tab:orange", "tab:red")):
            d = dims[name][t]
            ax.axhline(t * 100, color=color, lw=0.8, ls="--")
            if d is not None:
                ax.axvline(d, color=color, lw=0.8, ls=":")
                ax.annotate(f"{t:.0%}: {d}", (d, t * 100), textcoords="offset points", xytext=(-3, -11),
                            ha="right", fontsize=8, color=color)
        ax.set_xscale("log" if cum.size > 30 else "linear")
        ax.set_title(f"{name} ({cum.size} modes kept)")
        ax.set_xlabel("modes")
        ax.set_ylabel("cumulative variance (%)")
        ax.set_ylim(0, 101)
        ax.grid(alpha=0.3)
    rep.add_figure("variance", fig, "Cumulative share of variance of the shape, texture and combined "
                   "(appearance) PCAs; dotted lines: modes needed for 75%, 90%, 98%.",
                   data={k: {"variance_ratio": v, "cumulative": np.cumsum(v)} for k, v in curves.items()})
    rep.add_table("dims", [[k, dims[k][0.75], dims[k][0.90], dims[k][0.98], curves[k].size] for k in curves],
                  header=["model", "75%", "90%", "98%", "kept"], caption="Modes needed for a share of variance")


def _add_mean_face_and_modes(rep, model, *, n_modes, sigmas) -> None:
    """The mean face and a grid of the first ``n_modes`` modes at ``sigmas`` standard deviations."""
    rep.add_heading("Mean face and appearance modes")
    hw = (2 * model.frame.height, 2 * model.frame.width)
    mean_face = model.render(np.zeros(model.n_params), size=hw)
    rep.add_image("mean_face", mean_face, "Mean face (c = 0), rendered at twice the reference-frame size.")
    rows = mode_images(model, n_modes=n_modes, sigmas=sigmas, size=hw)
    fig, axes = new_figure(len(rows), len(sigmas), figsize=(1.7 * len(sigmas), 2.0 * len(rows)), squeeze=False)
    for i, row in enumerate(rows):
        for j, img in enumerate(row):
            ax = axes[i][j]
            ax.imshow(_rgb(img), cmap="gray" if img.ndim == 2 else None, vmin=0, vmax=255)
            ax.set_xticks([])
            ax.set_yticks([])
            if i == 0:
                ax.set_title(f"{sigmas[j]:+g} sd", fontsize=9)
            if j == 0:
                ax.set_ylabel(f"mode {i + 1}\n{model.variance_ratio[i]:.1%}", fontsize=9)
    rep.add_figure("modes", fig, f"First {len(rows)} appearance modes at {', '.join(f'{s:+g}' for s in sigmas)} "
                   "standard deviations (shape and texture vary together).",
                   data={"sigmas": list(sigmas), "sd": np.sqrt(model.eigenvalues[: len(rows)]),
                         "variance_ratio": model.variance_ratio[: len(rows)]})


def _add_errors(rep, errors) -> None:
    """A histogram of each per-sample error of ``errors`` (its 1-D arrays) and their summary."""
    rep.add_heading("Reconstruction errors")
    keys = [k for k, v in errors.items() if np.ndim(v) == 1]
    fig, axes = new_figure(1, len(keys), figsize=(4.2 * len(keys), 3.4), squeeze=False)
    summary = {}
    for ax, k in zip(axes[0], keys):
        v = np.asarray(errors[k], np.float64)
        v = v[np.isfinite(v)]
        ax.hist(v, bins=min(40, max(5, v.size // 3)), color="tab:blue", alpha=0.8)
        med = float(np.median(v))
        ax.axvline(med, color="k", ls="--", lw=1)
        unit = "px" if "shape" in k else "grey levels"
        ax.set_title(f"{k}: median {med:.2f} {unit}", fontsize=9)
        ax.set_xlabel(unit)
        ax.set_ylabel("samples")
        summary[k] = {"n": int(v.size), "mean": float(v.mean()), "median": med,
                      "p90": float(np.percentile(v, 90)), "max": float(v.max()),
                      "rms": float(np.sqrt(np.mean(v**2)))}
    rep.add_figure("errors", fig, "Distribution of the per-sample reconstruction errors.",
                   data={k: np.asarray(errors[k], np.float64) for k in keys})
    rep.add_json("errors", summary)
    rep.add_table("error_summary", [[k, s["n"], s["mean"], s["median"], s["p90"], s["max"]]
                                    for k, s in summary.items()],
                  header=["error", "n", "mean", "median", "p90", "max"])
