#!/usr/bin/env python3
"""Page images of a `g2sd report` PDF, and a check that they look like a report.

Renders every page of REPORT.pdf with PDFium (the `pypdfium2` package: `pip install pypdfium2
pillow`), independently of the typesetter that wrote it, writes `OUT/page-NN.png`, and checks
each page:

- it is not blank (some dark ink) and nothing is drawn outside the margins but the footer;
- a page whose text holds a figure caption ("Figure n.") carries colour (the figures' coloured
  lines and fills: more than 100 of the pixels sampled on a 2-pixel grid at scale 1.3), so a
  figure that failed to draw is caught. The threshold was set from the example report, where the
  least colourful figure page (the Lemma's thin lines) has 180 and a text page with blue code
  spans at most 85: a coarse check, not a tight one;
- the text layer holds no unset markup (`^{`, `_{`, `@fig:`, `@tab:`).

Prints one JSON object per page and exits 1 if a check fails, 2 if the PDF cannot be read or
PDFium is missing. Usage: `scripts/report-pages.py REPORT.pdf OUT [--scale 1.3]`.
"""

import json
import os
import re
import sys


def main(argv):
    if len(argv) < 3:
        print(__doc__.strip().splitlines()[-1], file=sys.stderr)
        return 2
    pdf_path, out = argv[1], argv[2]
    scale = float(argv[argv.index("--scale") + 1]) if "--scale" in argv else 1.3
    try:
        import pypdfium2 as pdfium
    except ImportError:
        print("pypdfium2 is missing: pip install pypdfium2 pillow", file=sys.stderr)
        return 2
    try:
        pdf = pdfium.PdfDocument(pdf_path)
    except Exception as e:  # PDFium's own error types differ between versions
        print(f"{pdf_path}: not a readable PDF: {e}", file=sys.stderr)
        return 2
    os.makedirs(out, exist_ok=True)
    failed = False
    for i in range(len(pdf)):
        page = pdf[i]
        text = page.get_textpage().get_text_range()
        image = page.render(scale=scale).to_pil().convert("RGB")
        image.save(os.path.join(out, f"page-{i + 1:02d}.png"))
        w, h = image.size
        pixels = image.load()
        margin = int(40 * scale)  # the typesetter's margin is 50 pt; the footer sits at 26 pt
        ink = colour = outside = 0
        for y in range(0, h, 2):
            for x in range(0, w, 2):
                r, g, b = pixels[x, y]
                if max(r, g, b) < 100:
                    ink += 1
                if max(r, g, b) - min(r, g, b) > 60:
                    colour += 1
                if min(r, g, b) < 200 and (x < margin or x > w - margin or y < margin):
                    outside += 1
        figure = re.search(r"Figure \d+\.", text) is not None
        markup = [m for m in ("^{", "_{", "@fig:", "@tab:") if m in text]
        checks = {
            "not blank": ink > 50,
            "inside the margins": outside == 0,
            "figure pages carry colour": colour > 100 if figure else True,
            "no unset markup": not markup,
        }
        ok = all(checks.values())
        failed |= not ok
        print(json.dumps({"page": i + 1, "figure": figure, "ink": ink, "colour": colour,
                          "outside": outside, "ok": ok,
                          "failed": [k for k, v in checks.items() if not v]}))
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
