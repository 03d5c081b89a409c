"""The HTML report of ``stereorefraction:correctdsm`` (no qgis import).

Maps of the height correction d_up and of the horizontal correction (size in colour,
direction by arrows) from the thinned cells the block runner keeps, the histogram
of d_up, the statistics, the accuracy check of the lattice, and the inputs and
models.  Built on report.py's page, table and figure helpers.
"""
import numpy as np

from .report import NO_PLOTS, esc, figure_to_img, new_figure, page, table

__all__ = ["dsm_report"]


def _maps(result):
    ov = result["overview"]
    step = result["overview_step"]
    grid = result["grid"]
    if ov.shape[1] == 0:
        return "<p>No corrected cell: nothing to map.</p>"
    ny, nx = -(-grid.height // step), -(-grid.width // step)
    r, c = (ov[0] // step).astype(int), (ov[1] // step).astype(int)
    up = np.full((ny, nx), np.nan)
    de = np.full((ny, nx), np.nan)
    dn = np.full((ny, nx), np.nan)
    up[r, c], de[r, c], dn[r, c] = ov[4], ov[2], ov[3]
    fig, ax = new_figure(7, 6)
    if fig is None:
        return NO_PLOTS
    out = []
    im = ax.imshow(up, cmap="viridis", interpolation="nearest")
    fig.colorbar(im, ax=ax, label="d_up (m)")
    ax.set_title("Height correction d_up")
    ax.set_xlabel(f"column (every {step} cells)")
    ax.set_ylabel(f"row (every {step} cells)")
    out.append(figure_to_img(fig, "map of d_up"))

    fig, ax = new_figure(7, 6)
    im = ax.imshow(np.hypot(de, dn), cmap="magma", interpolation="nearest")
    fig.colorbar(im, ax=ax, label="horizontal correction (m)")
    k = max(1, max(ny, nx) // 25)
    yy, xx = np.mgrid[0:ny:k, 0:nx:k]
    ax.quiver(xx, yy, de[::k, ::k], -dn[::k, ::k], color="w", angles="uv")
    ax.set_title("Horizontal correction (colour: size; arrows: direction, north up)")
    out.append(figure_to_img(fig, "map of the horizontal correction"))

    fig, ax = new_figure(7, 3.5)
    ax.hist(ov[4][np.isfinite(ov[4])], bins=60, color="#357")
    ax.set_xlabel("d_up (m)")
    ax.set_ylabel("cells (thinned)")
    ax.set_title("Height corrections")
    out.append(figure_to_img(fig, "histogram of d_up"))
    return "".join(out)


def dsm_report(result, inputs, warnings=()):
    """The report page.  ``result``: dsm.run.correct_dsm's dict; ``inputs``: (name,
    value) pairs of the run's parameters and models."""
    body = "<h2>Inputs and models</h2>" + table(["parameter", "value"], inputs, ["l", "l"])
    for w in warnings:
        body += f"<p class='warn'>{esc(w)}</p>"
    g = result["grid"]
    h0, h1 = result["height_range_m"]
    rows = [("grid (cells)", f"{g.width} × {g.height}"),
            ("height range (m)", f"{h0:.2f} … {h1:.2f}"),
            ("valid cells (CELLS_IN)", result["CELLS_IN"]),
            ("corrected (CELLS_CORRECTED)", result["CELLS_CORRECTED"]),
            ("nodata (CELLS_NODATA)", result["CELLS_NODATA"]),
            ("rejected (CELLS_REJECTED)", result["CELLS_REJECTED"]),
            ("RMS d_up (m)", f"{result['RMS_D_UP']:.4f}"),
            ("max |d_up| (m)", f"{result['MAX_D_UP']:.4f}"),
            ("max horizontal correction (m)", f"{result['MAX_D_HORIZONTAL']:.4f}"),
            ("resampling iterations (largest)", result["resampling_iterations"]),
            ("blocks", result["blocks"]),
            ("per-cell loops", result.get("kernels", "—"))]
    body += "<h2>Statistics</h2>" + table(["statistic", "value"], rows, ["l", ""])
    if result["reasons"]:
        body += "<h2>Rejected cells</h2>" + table(
            ["reason", "cells"], sorted(result["reasons"].items()), ["l", ""])
    ni, nj, nh = result["lattice_nodes"]
    acc = result["accuracy_m"]
    if acc > 0:
        lin = result.get("cells_linearized", 0)
        kinked = (f" ({lin} of them in the {result.get('lattice_kink_boxes', 0)} boxes a "
                  f"kink of a radial distortion table crosses, through the lattice "
                  f"linearized in the image displacement, each such box checked at its "
                  f"centre and at random points)" if lin else "")
        check = (f"<p>Lattice of {ni} × {nj} × {nh} nodes: {result['cells_interpolated']} "
                 f"cells interpolated{kinked}, {result['cells_exact']} corrected exactly "
                 f"(boxes at the edge of the photos' coverage or failing their check: "
                 f"{result['lattice_exact_boxes']} of the "
                 f"{result.get('lattice_occupied_boxes', result['lattice_boxes'])} boxes "
                 f"where cells lie, of {result['lattice_boxes']}). "
                 f"{result['lattice_checks']} box centres and a sample of real cells of "
                 f"every block were compared with exact correction: the largest difference "
                 f"found is <b>{result['ACCURACY_CHECKED'] * 1000:.4f} mm</b> "
                 f"(ACCURACY_CHECKED; requested {acc * 1000:g} mm).</p>")
    else:
        check = ("<p>ACCURACY = 0: every cell was corrected exactly "
                 f"({result['cells_exact']} cells).</p>")
    body += "<h2>Accuracy check</h2>" + check
    body += ("<p class='note'>Each valid cell is corrected as a point in back-projection "
             "mode; the corrected surface is resampled back onto the input grid by "
             "solving p + dH(p) = q by fixed-point iteration, so on sloped terrain the "
             "height at a cell includes the effect of the horizontal shift (method §9). "
             "d_east, d_north, d_up: the correction in the local East-North-Up frame.</p>")
    body += "<h2>Maps</h2>" + _maps(result)
    return page("Stereo DSM correction report", body)
