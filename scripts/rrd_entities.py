#!/usr/bin/env python3
"""Prints, as JSON, the entity paths of a Rerun recording (.rrd) with the rows logged to each:
{"entities": {"/path": rows, ...}, "blueprint": true|false}. Reads the file with the `rerun`
command of rerun-sdk 0.36.3 (the version of the rerun crate we write with): `rerun rrd print`
lists every chunk with its entity path and row count. Blueprint entities (/viewport,
/container/..., /view/...) are reported apart, and the timeline the blueprint's time panel
opens on as "time_panel" (null when the blueprint sets none), read from the table contents that
`rerun rrd print -vvv` prints."""
import json
import os
import re
import subprocess
import sys

rerun = os.path.join(os.path.dirname(sys.executable), "rerun")
out = subprocess.run([rerun, "rrd", "print", sys.argv[1]], capture_output=True, text=True, check=True)
chunk = re.compile(r"Chunk\(\S+\) with (\d+) rows \([^)]*\) - (\S+) - data columns")
entities, blueprint = {}, False
for line in out.stdout.splitlines():
    m = chunk.search(line)
    if not m:
        continue
    rows, path = int(m.group(1)), m.group(2)
    if path == "/viewport" or path.startswith(("/container/", "/view/")):
        blueprint = True
        continue
    entities[path] = entities.get(path, 0) + rows
time_panel = None
if blueprint:
    full = subprocess.run([rerun, "rrd", "print", "-vvv", sys.argv[1]], capture_output=True,
                          text=True, check=True, env={**os.environ, "COLUMNS": "1000"})
    lines = full.stdout.splitlines()
    for i, line in enumerate(lines):
        if "entity_path: /time_panel" in line:
            for row in lines[i:]:
                if row.lstrip("│ ").startswith("row_"):
                    cell = row.rstrip(" │").split("┆")[-1].strip()
                    time_panel = cell.strip("[]").strip() or None
                    break
            break
print(json.dumps({"entities": entities, "blueprint": blueprint, "time_panel": time_panel}))
