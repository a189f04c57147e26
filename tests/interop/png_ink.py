"""Prints how much of a PNG (a screenshot) is not background: the share of
pixels that differ from the most common colour, and the number of distinct
colours. Read with Pillow, not with anything of ours."""
import json
import sys

from PIL import Image

img = Image.open(sys.argv[1]).convert("RGB")
pixels = list(img.getdata())
counts = {}
for p in pixels:
    counts[p] = counts.get(p, 0) + 1
background, n = max(counts.items(), key=lambda kv: kv[1])
print(json.dumps({
    "width": img.width,
    "height": img.height,
    "ink": 1.0 - n / len(pixels),
    "colours": len(counts),
    "background": background,
}))
