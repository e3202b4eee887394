#!/usr/bin/env python3
"""Opens a URL of `lmbope view` in headless Chromium (Debian's /usr/bin/chromium, driven by
playwright-core; no browser download), waits for the web viewer to draw the recording, and
saves a screenshot. Prints JSON: {"png": PATH, "distinct_colors": N, "viewport_colors": V,
"title": T, "waited_s": S}. The viewer's own panels (sources, selection, streams) have hundreds
of colours with no data at all, so what tells a drawn recording is its viewport, the central
panel: one colour (blank) while nothing is shown, hundreds once the blueprint's table and plots
are drawn. Software rendering (SwiftShader): no GPU needed.
    web_viewer_check.py URL OUT.png [WAIT_SECONDS]"""
import json
import sys

from playwright.sync_api import sync_playwright
import struct
import zlib


def distinct_colors(path, region=(0.0, 0.0, 1.0, 1.0)):
    """Distinct RGB colours of a PNG within `region` (x0, y0, x1, y1 as fractions of the
    width and height; every 2nd pixel of every 4th row), decoded with zlib."""
    data = open(path, "rb").read()
    pos, idat, width, height, ctype = 8, b"", 0, 0, 0
    while pos < len(data):
        (n,) = struct.unpack(">I", data[pos : pos + 4])
        kind = data[pos + 4 : pos + 8]
        body = data[pos + 8 : pos + 8 + n]
        if kind == b"IHDR":
            width, height, _, ctype = struct.unpack(">IIBB", body[:10])
        elif kind == b"IDAT":
            idat += body
        pos += 12 + n
    bpp = 4 if ctype == 6 else 3
    raw = zlib.decompress(idat)
    stride = width * bpp
    prev = bytearray(stride)
    colors = set()
    for y in range(height):
        f = raw[y * (stride + 1)]
        line = bytearray(raw[y * (stride + 1) + 1 : (y + 1) * (stride + 1)])
        for i in range(stride):
            a = line[i - bpp] if i >= bpp else 0
            b = prev[i]
            c = prev[i - bpp] if i >= bpp else 0
            if f == 1:
                line[i] = (line[i] + a) & 255
            elif f == 2:
                line[i] = (line[i] + b) & 255
            elif f == 3:
                line[i] = (line[i] + (a + b) // 2) & 255
            elif f == 4:
                pa, pb, pc = abs(b - c), abs(a - c), abs(a + b - 2 * c)
                pr = a if pa <= pb and pa <= pc else (b if pb <= pc else c)
                line[i] = (line[i] + pr) & 255
        x0, y0, x1, y1 = region
        if y % 4 == 0 and int(y0 * height) <= y < int(y1 * height):
            for x in range(int(x0 * width), int(x1 * width), 2):
                colors.add(bytes(line[x * bpp : x * bpp + 3]))
        prev = line
    return colors



# The central panel of a 1400 x 900 page: right of the sources / blueprint panel (195 px),
# left of the selection panel (from 1080 px), below the top bar and the tab strip, above the
# time panel (from 660 px).
VIEWPORT = (0.15, 0.045, 0.77, 0.73)

url, png = sys.argv[1], sys.argv[2]
wait = float(sys.argv[3]) if len(sys.argv) > 3 else 90.0
with sync_playwright() as p:
    browser = p.chromium.launch(
        executable_path="/usr/bin/chromium",
        args=[
            "--no-sandbox",
            "--use-gl=angle",
            "--use-angle=swiftshader",
            "--enable-unsafe-swiftshader",
            "--disable-background-networking",
            "--disable-component-update",
            "--disable-sync",
            "--no-first-run",
        ],
    )
    page = browser.new_page(viewport={"width": 1400, "height": 900})
    page.goto(url)
    # The viewer compiles 41 MB of wasm in software first, then streams the recording: poll
    # until the viewport (between the side panels, above the time panel) has drawn, or the
    # wait is over.
    waited, count, viewport = 0.0, 0, 0
    while True:
        page.wait_for_timeout(5000)
        waited += 5
        page.screenshot(path=png)
        viewport = len(distinct_colors(png, VIEWPORT))
        if viewport > 100 or waited >= wait:
            break
    count = len(distinct_colors(png))
    title = page.title()
    browser.close()
print(json.dumps({"png": png, "distinct_colors": count, "viewport_colors": viewport,
                  "title": title, "waited_s": waited}))

