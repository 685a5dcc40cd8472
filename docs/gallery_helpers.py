"""What the gallery of ``examples/`` needs beyond sphinx-gallery's defaults.

:class:`GalleryOrder` puts the examples in reading order.

:func:`figure_scraper` shows the figures that pyplot does not manage: phasepose
draws its pictures on plain :class:`matplotlib.figure.Figure` objects (no GUI, no
pyplot state: :mod:`phasepose.plots`), which the gallery's matplotlib scraper
does not see.  It shows every such figure that a code block of an example left
in the example's namespace, once.  It runs before the matplotlib scraper, which
closes pyplot's figures.
"""

from __future__ import annotations

import weakref

_SHOWN: "weakref.WeakSet" = weakref.WeakSet()


def figure_scraper(block, block_vars, gallery_conf):
    """Save the new plain figures of ``block_vars['example_globals']`` and return their rST."""
    from matplotlib.figure import Figure
    from sphinx_gallery.scrapers import figure_rst

    paths = []
    images = block_vars["image_path_iterator"]
    for value in list(block_vars["example_globals"].values()):
        if not isinstance(value, Figure) or value in _SHOWN:
            continue
        _SHOWN.add(value)
        if value.canvas.manager is None:  # pyplot's figures are the matplotlib scraper's
            path = next(images)
            value.savefig(path, dpi=100)
            paths.append(path)
    return figure_rst(paths, gallery_conf["src_dir"])


class GalleryOrder:
    """Sort key of the examples: the order a newcomer reads them in, then by name."""

    ORDER = ("plot_measure_one_image.py", "plot_design_and_export.py", "plot_campaign.py",
             "plot_robustness_occlusion.py")

    def __init__(self, src_dir):
        self.src_dir = src_dir

    def __call__(self, filename):
        name = str(filename)
        return (self.ORDER.index(name) if name in self.ORDER else len(self.ORDER), name)

    def __repr__(self):  # sphinx-gallery compares configurations by repr
        return f"GalleryOrder{self.ORDER}"
