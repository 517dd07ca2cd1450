"""What the commands write: plain-text tables and figure files (without pyplot)."""

import os

__all__ = ["FORMATS", "figure", "save", "print_table", "fmt_time"]

#: Figure formats the commands offer.
FORMATS = ("png", "pdf", "svg")


def figure(nrows=1, ncols=1, figsize=(6.4, 4.0), sharex=False):
    """A figure without pyplot: no GUI backend, nothing to close."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=figsize, layout="constrained")
    axes = fig.subplots(nrows, ncols, squeeze=False, sharex=sharex)
    return fig, axes


def save(fig, out, name, written, dpi=300):
    path = os.path.join(out, name)
    fig.savefig(path, dpi=dpi)
    written.append(path)


def print_table(rows, header, stream):
    cells = [header] + rows
    widths = [max(len(r[k]) for r in cells) for k in range(len(header))]
    line = "  ".join("-" * w for w in widths)
    print("  ".join(h.ljust(w) for h, w in zip(header, widths, strict=True)), file=stream)
    print(line, file=stream)
    for r in rows:
        print(
            "  ".join(
                c.ljust(w) if k == 0 else c.rjust(w)
                for k, (c, w) in enumerate(zip(r, widths, strict=True))
            ),
            file=stream,
        )


def fmt_time(seconds):
    return f"{1e3 * seconds:.1f} ms" if seconds < 1 else f"{seconds:.2f} s"
