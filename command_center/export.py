"""A run's victims, robot tracks and anchors as files that GIS tools open.

    python -m command_center export --format geojson|kml|csv --out FILE [--run ID | --db FILE]

Reads the run's database (no site needs to be running): the victims of the last
localization pass, every robot's fixes in epoch order, the anchors as announced.
All positions are WGS84 (degrees; heights above the ellipsoid, m).

- GeoJSON (RFC 7946, written with the ``geojson`` package): a FeatureCollection;
  victims and anchors are Points, each robot's track a LineString, coordinates
  ``[lon, lat, alt]``; properties name the kind, id, sigma, detections, first and
  last seen (UTC ISO 8601).
- KML 2.2 (``simplekml``): folders Victims, Anchors, Tracks.
- CSV: one row per victim, anchor and track point: ``kind,id,lat_deg,lon_deg,alt_m,
  sigma_m,detections,first_seen_utc,last_seen_utc,t_utc,alive``.
"""

from __future__ import annotations

import csv
import io
from datetime import datetime, timezone

__all__ = ["FORMATS", "export", "utc"]

FORMATS = {"geojson": ("application/geo+json", "geojson"), "kml": ("application/vnd.google-earth.kml+xml", "kml"),
           "csv": ("text/csv; charset=utf-8", "csv")}


def utc(t_unix: float | None) -> str:
    """UTC ISO 8601 to the millisecond ('' for None)."""
    if t_unix is None:
        return ""
    return datetime.fromtimestamp(t_unix, timezone.utc).strftime("%Y-%m-%dT%H:%M:%S.%f")[:-3] + "Z"


def _geojson(data: dict) -> str:
    import geojson
    feats = []
    for v in data["victims"]:
        feats.append(geojson.Feature(
            geometry=geojson.Point((v["lon_deg"], v["lat_deg"], v["alt_m"])),
            properties={"kind": "victim", "id": v["id"], "sigma_m": v["sigma_m"], "detections": v["detections"],
                        "first_seen_utc": utc(v["first_seen"]), "last_seen_utc": utc(v["last_seen"]),
                        "run_id": data["run_id"]}))
    for a in data["anchors"]:
        feats.append(geojson.Feature(geometry=geojson.Point((a["lon_deg"], a["lat_deg"], a["alt_m"])),
                                     properties={"kind": "anchor", "id": a["anchor_id"],
                                                 "pulse_index": a["pulse_index"], "run_id": data["run_id"]}))
    for rid, pts in sorted(data["tracks"].items()):
        if len(pts) < 2:
            continue
        feats.append(geojson.Feature(
            geometry=geojson.LineString([(p["lon_deg"], p["lat_deg"], p["alt_m"]) for p in pts]),
            properties={"kind": "track", "id": rid, "fixes": len(pts), "start_utc": utc(pts[0]["t_unix"]),
                        "end_utc": utc(pts[-1]["t_unix"]), "run_id": data["run_id"]}))
    fc = geojson.FeatureCollection(feats)
    if not fc.is_valid:
        raise ValueError(f"export: invalid GeoJSON: {fc.errors()}")
    return geojson.dumps(fc, indent=1)


def _kml(data: dict) -> str:
    import simplekml
    k = simplekml.Kml(name=f"UWB rescue site, run {data['run_id']}")
    fv, fa, ft = k.newfolder(name="Victims"), k.newfolder(name="Anchors"), k.newfolder(name="Tracks")
    for v in data["victims"]:
        p = fv.newpoint(name=f"victim {v['id']}", coords=[(v["lon_deg"], v["lat_deg"], v["alt_m"])])
        p.description = (f"sigma {v['sigma_m']:.2f} m, {v['detections']} detections, first seen "
                         f"{utc(v['first_seen'])}, last seen {utc(v['last_seen'])}")
        for key in ("sigma_m", "detections"):
            p.extendeddata.newdata(key, v[key])
    for a in data["anchors"]:
        p = fa.newpoint(name=a["anchor_id"], coords=[(a["lon_deg"], a["lat_deg"], a["alt_m"])])
        p.description = f"pulse {a['pulse_index']}"
    for rid, pts in sorted(data["tracks"].items()):
        if len(pts) >= 2:
            ln = ft.newlinestring(name=f"robot {rid}", coords=[(p["lon_deg"], p["lat_deg"], p["alt_m"]) for p in pts])
            ln.description = f"{len(pts)} fixes, {utc(pts[0]['t_unix'])} to {utc(pts[-1]['t_unix'])}"
    return k.kml()


def _csv(data: dict) -> str:
    out = io.StringIO()
    w = csv.writer(out, lineterminator="\n")
    w.writerow(["kind", "id", "lat_deg", "lon_deg", "alt_m", "sigma_m", "detections", "first_seen_utc",
                "last_seen_utc", "t_utc", "alive"])
    for v in data["victims"]:
        w.writerow(["victim", v["id"], f"{v['lat_deg']:.8f}", f"{v['lon_deg']:.8f}", f"{v['alt_m']:.3f}",
                    f"{v['sigma_m']:.3f}", v["detections"], utc(v["first_seen"]), utc(v["last_seen"]), "", ""])
    for a in data["anchors"]:
        w.writerow(["anchor", a["anchor_id"], f"{a['lat_deg']:.8f}", f"{a['lon_deg']:.8f}", f"{a['alt_m']:.3f}",
                    "", "", "", "", "", a.get("alive", "")])
    for rid, pts in sorted(data["tracks"].items()):
        for p in pts:
            w.writerow(["track", rid, f"{p['lat_deg']:.8f}", f"{p['lon_deg']:.8f}", f"{p['alt_m']:.3f}",
                        "", "", "", "", utc(p["t_unix"]), ""])
    return out.getvalue()


def export(data: dict, fmt: str) -> tuple[bytes, str, str]:
    """``data`` (``run_id``, ``victims`` and ``anchors`` as the queries answer them, with times
    in Unix seconds; ``tracks``: robot -> points ``{lat_deg, lon_deg, alt_m, t_unix}``) in
    ``fmt``: (file bytes, content type, file name)."""
    if fmt not in FORMATS:
        raise ValueError(f"unknown export format {fmt!r}: choose one of {', '.join(FORMATS)}")
    text = {"geojson": _geojson, "kml": _kml, "csv": _csv}[fmt](data)
    ctype, ext = FORMATS[fmt]
    return text.encode(), ctype, f"uwb-{data['run_id']}.{ext}"
