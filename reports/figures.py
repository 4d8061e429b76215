"""Figures drawn with OpenCV (already a dependency): heat maps and horizontal bar charts as PNG."""
from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

FONT = cv2.FONT_HERSHEY_SIMPLEX
WHITE, BLACK, GREY = (255, 255, 255), (0, 0, 0), (150, 150, 150)


def _text(img, s: str, xy, scale=0.45, colour=BLACK, thick=1) -> None:
    cv2.putText(img, s, (int(xy[0]), int(xy[1])), FONT, scale, colour, thick, cv2.LINE_AA)


def _text_width(s: str, scale=0.45, thick=1) -> int:
    """Width in pixels of ``s`` as :func:`_text` draws it."""
    return cv2.getTextSize(s, FONT, scale, thick)[0][0]


def heat_map(path: Path, values: np.ndarray, counts: np.ndarray, rows: list[str], cols: list[str], title: str) -> Path:
    """(R, C) values in [0, 1] (NaN: no data) as coloured cells labelled with value and count."""
    cw, ch, left, top = 110, 44, 120, 60
    R, C = values.shape
    img = np.full((top + R * ch + 20, left + C * cw + 20, 3), 255, np.uint8)
    _text(img, title, (10, 24), 0.6, thick=2)
    for j, c in enumerate(cols):
        _text(img, c, (left + j * cw + 8, top - 10))
    for i, r in enumerate(rows):
        _text(img, r, (8, top + i * ch + ch // 2 + 5))
        for j in range(C):
            x0, y0 = left + j * cw, top + i * ch
            v = values[i, j]
            if np.isnan(v):
                colour = (235, 235, 235)
            else:
                colour = tuple(int(c) for c in cv2.applyColorMap(np.uint8([[int(255 * v)]]), cv2.COLORMAP_INFERNO)[0, 0])
            cv2.rectangle(img, (x0, y0), (x0 + cw - 2, y0 + ch - 2), colour, -1)
            label = "-" if np.isnan(v) else f"{v:.0%} (n={int(counts[i, j])})"
            _text(img, label, (x0 + 6, y0 + ch // 2 + 5), 0.4, WHITE if not np.isnan(v) and v < 0.6 else BLACK)
    path.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(path), img)
    return path


def bar_chart(path: Path, labels: list[str], values: list[float], title: str, fmt: str = "{:.0f}",
              lows: list[float] | None = None, highs: list[float] | None = None) -> Path:
    """Horizontal bars, one per label, optionally with [low, high] interval whiskers."""
    bw, bh, top = 420, 26, 50
    left = max([210, *(_text_width(lab) + 16 for lab in labels)])  # a label never runs under its bar
    vmax = max([*values, *(highs or []), 1e-9])
    img = np.full((top + len(labels) * bh + 20, max(left + bw + 110, _text_width(title, 0.6, 2) + 20), 3), 255,
                  np.uint8)
    _text(img, title, (10, 26), 0.6, thick=2)
    for i, (lab, v) in enumerate(zip(labels, values)):
        y = top + i * bh
        _text(img, lab, (8, y + 17))
        w = int(bw * v / vmax)
        cv2.rectangle(img, (left, y + 4), (left + max(w, 1), y + bh - 4), (180, 110, 40), -1)
        end = left + max(w, 1)
        if lows is not None and highs is not None:
            a, b = int(left + bw * lows[i] / vmax), int(left + bw * highs[i] / vmax)
            cv2.line(img, (a, y + bh // 2), (b, y + bh // 2), BLACK, 1)
            for x in (a, b):
                cv2.line(img, (x, y + 7), (x, y + bh - 7), BLACK, 1)
            end = max(end, b)
        _text(img, fmt.format(v), (end + 8, y + 17))
    path.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(path), img)
    return path
