"""A 5 × 7 pixel font for the labels of the rendered frames (numpy only, no font files).

:data:`GLYPHS` maps a character to its five columns, each a 7-bit mask with the top row in the
lowest bit (the classic 5 × 7 LCD font: printable ASCII, plus ``±`` and ``ξ``); :func:`draw_text` stamps
a string into an RGB image. A character without a glyph is drawn as a box.
"""

from __future__ import annotations

import functools

import numpy as np

__all__ = ["GLYPHS", "draw_text", "text_width", "GLYPH_WIDTH", "GLYPH_HEIGHT"]

GLYPH_WIDTH, GLYPH_HEIGHT = 5, 7
_ASCII = (  # characters 32 (space) to 126 (~), five columns each
    "0000000000 00005f0000 0007000700 147f147f14 242a7f2a12 2313086462 3649552250 0005030000 "
    "001c224100 0041221c00 082a1c2a08 08083e0808 0050300000 0808080808 0060600000 2010080402 "
    "3e5149453e 00427f4000 4261514946 2141454b31 1814127f10 2745454539 3c4a494930 0171090503 "
    "3649494936 064949291e 0036360000 0056360000 0008142241 1414141414 4122140800 0201510906 "
    "3249794136 7e1111117e 7f49494936 3e41414122 7f4141221c 7f49494941 7f09090101 3e41415132 "
    "7f0808087f 00417f4100 2040413f01 7f08142241 7f40404040 7f0204027f 7f0408107f 3e4141413e "
    "7f09090906 3e4151215e 7f09192946 4649494931 01017f0101 3f4040403f 1f2040201f 7f2018207f "
    "6314081463 0304780403 6151494543 00007f4141 0204081020 41417f0000 0402010204 4040404040 "
    "0001020400 2054545478 7f48444438 3844444420 384444487f 3854545418 087e090102 081454543c "
    "7f08040478 00447d4000 2040443d00 007f102844 00417f4000 7c04180478 7c08040478 3844444438 "
    "7c14141408 081414187c 7c08040408 4854545420 043f444020 3c4040207c 1c2040201c 3c4030403c "
    "4428102844 0c5050503c 4464544c44 0008364100 00007f0000 0041360800 08082a1c08"
)
GLYPHS: dict[str, tuple[int, ...]] = {
    chr(32 + k): tuple(int(code[2 * c : 2 * c + 2], 16) for c in range(GLYPH_WIDTH))
    for k, code in enumerate(_ASCII.split())
}
GLYPHS["±"] = (0x44, 0x44, 0x5F, 0x44, 0x44)
GLYPHS["ξ"] = (0x10, 0x2B, 0x25, 0x25, 0x45)  # rows .XXXX .X... ..XXX .X... X.... .XXX. ....X
_BOX = (0x7F, 0x41, 0x41, 0x41, 0x7F)


def text_width(text: str, scale: int = 1) -> int:
    """Pixels ``text`` takes across (one column of space after each glyph)."""
    return len(text) * (GLYPH_WIDTH + 1) * scale


@functools.lru_cache(maxsize=2048)
def _mask(text: str) -> np.ndarray:
    """The font pixels of ``text`` as a boolean image ``(GLYPH_HEIGHT, text_width(text))``, made
    once per string (a frame's labels repeat from frame to frame: stamping them pixel by pixel in
    Python was a third of a frame's drawing)."""
    mask = np.zeros((GLYPH_HEIGHT, text_width(text)), dtype=bool)
    for k, char in enumerate(text):
        for c, bits in enumerate(GLYPHS.get(char, _BOX)):
            for r in range(GLYPH_HEIGHT):
                mask[r, k * (GLYPH_WIDTH + 1) + c] = bool(bits >> r & 1)
    mask.flags.writeable = False
    return mask


def draw_text(img: np.ndarray, x: int, y: int, text: str, color, scale: int = 1) -> None:
    """Stamp ``text`` with its top-left corner at pixel ``(x, y)``; a font pixel (``scale`` image
    pixels across) that does not fit inside ``img`` whole is left out.

    :param scale: pixels per font pixel
    """
    height, width = img.shape[:2]
    mask = _mask(text)
    # the font pixels that fit whole: columns c with 0 <= x + c s and x + (c + 1) s <= width
    c0, r0 = max(0, -(x // scale)), max(0, -(y // scale))
    c1 = min(mask.shape[1], (width - x) // scale) if width >= x else 0
    r1 = min(mask.shape[0], (height - y) // scale) if height >= y else 0
    if c0 >= c1 or r0 >= r1:
        return
    part = mask[r0:r1, c0:c1]
    if scale != 1:
        part = np.repeat(np.repeat(part, scale, axis=0), scale, axis=1)
    top, left = y + r0 * scale, x + c0 * scale
    img[top : top + part.shape[0], left : left + part.shape[1]][part] = color
