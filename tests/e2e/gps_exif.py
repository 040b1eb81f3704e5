#!/usr/bin/env python3
"""Photo positions (run by scripts/test): vop's EXIF GPS reader against Pillow's, the ENU frame
against an independent numpy computation, photos without GPS, a pose-prior file with a bad line,
and a deliberately wrong position that must not prevent a verified pair.
"""
import json
import math
import os
import shutil
import subprocess
import tempfile

import numpy as np
from PIL import Image
from tests.e2e import check

VOP = os.environ.get("VOP_BIN", "target/debug/vop")
DRONE = "fixtures/drone_gps"
NO_GPS = "fixtures/sacre_coeur/02928139_3448003521.jpg"


def vop(*args, expect=0):
    r = subprocess.run([VOP, *args], capture_output=True, text=True)
    check(r.returncode == expect, f"vop {args}: exit {r.returncode}\n{r.stderr}")
    return r


def pillow_gps(path):
    gps = Image.open(path).getexif().get_ifd(0x8825)

    def deg(v):
        return float(v[0]) + float(v[1]) / 60 + float(v[2]) / 3600

    lat, lon = deg(gps[2]), deg(gps[4])
    lat = -lat if gps.get(1) == "S" else lat
    lon = -lon if gps.get(3) == "W" else lon
    alt = float(gps.get(6, 0.0)) * (-1 if gps.get(5) in (1, b"\x01") else 1)
    return lat, lon, alt


def ecef(lat, lon, h):
    a, f = 6378137.0, 1 / 298.257223563
    e2 = f * (2 - f)
    lat, lon = math.radians(lat), math.radians(lon)
    n = a / math.sqrt(1 - e2 * math.sin(lat) ** 2)
    return np.array([(n + h) * math.cos(lat) * math.cos(lon), (n + h) * math.cos(lat) * math.sin(lon),
                     (n * (1 - e2) + h) * math.sin(lat)])


def enu(p, o):
    lat, lon = math.radians(o[0]), math.radians(o[1])
    r = np.array([[-math.sin(lon), math.cos(lon), 0],
                  [-math.sin(lat) * math.cos(lon), -math.sin(lat) * math.sin(lon), math.cos(lat)],
                  [math.cos(lat) * math.cos(lon), math.cos(lat) * math.sin(lon), math.sin(lat)]])
    return r @ (ecef(*p) - ecef(*o))


def main():
    with tempfile.TemporaryDirectory() as d:
        imgs = os.path.join(d, "imgs")
        shutil.copytree(DRONE, imgs)
        shutil.copy(NO_GPS, os.path.join(imgs, "phone_no_gps.jpg"))
        rep = os.path.join(d, "r.json")
        vop("pairs", imgs, "--out", os.path.join(d, "p.txt"), "--report", rep, "--no-upsample", "-q")
        sp = json.load(open(rep))["spatial"]
        by_name = {p["name"]: p for p in sp["positions"]}
        check(by_name["phone_no_gps.jpg"]["enu"] is None and by_name["phone_no_gps.jpg"]["source"] is None)
        check(sp["stats"]["with_position"] == 4 and sp["stats"]["without_position"] == 1, sp["stats"])
        truth = {n: pillow_gps(os.path.join(DRONE, n)) for n in os.listdir(DRONE)}
        for n, (lat, lon, alt) in truth.items():
            p = by_name[n]
            check(p["source"] == "exif", p)
            check(abs(p["lat_deg"] - lat) < 1e-9 and abs(p["lon_deg"] - lon) < 1e-9, (p, lat, lon))
            check(abs(p["alt_m"] - alt) < 1e-6, (p, alt))
        origin = tuple(np.mean([truth[n] for n in truth], axis=0))
        for n in truth:
            want = enu(truth[n], origin)
            got = np.array(by_name[n]["enu"])
            check(np.linalg.norm(got - want) < 0.01, (n, got, want))
        spread = max(np.linalg.norm(np.array(by_name[a]["enu"]) - np.array(by_name[b]["enu"])) for a in truth for b in truth)
        print(f"e2e_gps: EXIF GPS of {len(truth)} photos equals Pillow's; ENU within 1 cm (spread {spread:.1f} m)")

        # A pose prior with a bad line: one line naming file:line, exit 1.
        bad = os.path.join(d, "bad.csv")
        open(bad, "w").write("name,x,y,z\nDJI_0018.jpg,0,0,0\nDJI_0019.jpg,1,oops,0\n")
        r = vop("pairs", DRONE, "--out", os.path.join(d, "q.txt"), "--pose-prior", bad, "-q", expect=1)
        check("bad.csv:3" in r.stderr, r.stderr)

        # A wrong position: one photo 10 km away. Its overlap candidates are still tried, so it
        # keeps a verified pair and the scene stays whole.
        prior = os.path.join(d, "prior.csv")
        names = sorted(truth)
        rows = [f"{n},{by_name[n]['enu'][0]},{by_name[n]['enu'][1]},{by_name[n]['enu'][2]}" for n in names]
        rows[0] = f"{names[0]},10000,10000,0"
        open(prior, "w").write("\n".join(rows) + "\n")
        rep2 = os.path.join(d, "r2.json")
        vop("pairs", DRONE, "--out", os.path.join(d, "w.txt"), "--pose-prior", prior, "--report", rep2,
            "--no-upsample", "-q")
        r2 = json.load(open(rep2))
        check(r2["spatial"]["positions"][0]["source"] == "pose-prior")
        check([s["size"] for s in r2["scenes"]] == [4], r2["scenes"])
        check(any(names[0] in (e["a"], e["b"]) for e in r2["edges"]), "the moved photo keeps a verified pair")
    print("e2e_gps: ok")


if __name__ == "__main__":
    main()
