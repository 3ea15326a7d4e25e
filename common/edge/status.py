"""The launcher's live status: one snapshot, shown as a table that redraws in place on a
terminal (``rich``) or as one plain line per update when the output is a file or a pipe.

A snapshot is a dict::

    {"t_s": 12.0, "site": "demo", "run_id": "...", "url": "http://...",
     "anchors": {"A1": True, ...}, "robots": [{"id": "R1", "fixes_per_s": 9.8,
     "error_mm": 11.0 or None, "held_out": {"A2": "moved"},
     "realtime": {"busy": 0.63, "lost_fraction": 0.0, "overloaded": False} or None}],
     "victims": [{"id": 1, "enu_m": [...], "sigma_m": 0.1, "detections": 40}],
     "warnings": ["R1: anchor A2 moved: ..."]}
"""

from __future__ import annotations

__all__ = ["plain_line", "status_table", "realtime_words"]


def plain_line(s: dict) -> str:
    """One line a log keeps (the format the site tests and benchmarks read)."""
    alive = sorted(a for a, up in s["anchors"].items() if up)
    parts = [f"t={s['t_s']:5.0f}s", f"anchors alive {len(alive)} [{','.join(alive)}]"]
    for r in s["robots"]:
        e = f", error {r['error_mm']:.1f} mm" if r.get("error_mm") is not None else ""
        out = r.get("held_out") or {}
        h = f", holding out {','.join(f'{a}({k})' for a, k in sorted(out.items()))}" if out else ""
        rt = f", {realtime_words(r.get('realtime'))}" if r.get("realtime") else ""
        parts.append(f"{r['id']}: {r['fixes_per_s']:.1f} fixes/s{e}{h}{rt}")
    vic = s["victims"]
    parts.append(f"victims {len(vic)}" + (" " + " ".join(
        f"#{v['id']}({v['enu_m'][0]:.2f},{v['enu_m'][1]:.2f})" for v in vic) if vic else ""))
    return " | ".join(parts)


def realtime_words(rt: dict | None) -> str:
    """A robot's last real-time status in a few words: its main thread's share of the time on
    a core and the epochs it lost, over its last report window."""
    if not rt:
        return "-"
    return (f"{'OVERLOADED' if rt['overloaded'] else 'keeps up'} (busy {100 * rt['busy']:.0f} %, "
            f"lost {100 * rt['lost_fraction']:.1f} %)")


def status_table(s: dict, rate_hz: float = 10.0):
    """The snapshot as a ``rich`` renderable: a header, then anchors, robots, victims and the
    latest warnings."""
    from rich.console import Group
    from rich.table import Table
    from rich.text import Text

    head = Text.assemble(("UWB rescue site ", "bold"), (s.get("site", ""), "bold cyan"),
                         f"  run {s.get('run_id', '?')}  t={s['t_s']:.0f} s")
    if s.get("url"):
        head.append(f"\nsite map: {s['url']}", style="underline")
    anchors = Table(title="anchors", title_justify="left", expand=False, box=None, pad_edge=False)
    up = [a for a, ok in sorted(s["anchors"].items()) if ok]
    down = [a for a, ok in sorted(s["anchors"].items()) if not ok]
    anchors.add_column("alive", style="green")
    anchors.add_column("gone", style="dim")
    anchors.add_row(f"{len(up)}: " + " ".join(up), " ".join(down) or "-")
    robots = Table(title="robots", title_justify="left", box=None, pad_edge=False)
    for col, just in (("robot", "left"), ("fixes/s", "right"), ("error (truth)", "right"), ("real time", "left"),
                      ("held out", "left")):
        robots.add_column(col, justify=just)
    for r in s["robots"]:
        rate = r["fixes_per_s"]
        style = "green" if rate >= 0.9 * rate_hz else ("yellow" if rate > 0 else "red")
        err = "-" if r.get("error_mm") is None else f"{r['error_mm']:.1f} mm"
        held = ", ".join(f"{a} ({k})" for a, k in sorted((r.get("held_out") or {}).items())) or "-"
        rt = r.get("realtime")
        robots.add_row(r["id"], Text(f"{rate:.1f}", style=style), err,
                       Text(realtime_words(rt), style="red" if rt and rt["overloaded"] else ""), held)
    victims = Table(title=f"victims: {len(s['victims'])}", title_justify="left", box=None, pad_edge=False)
    for col in ("id", "east m", "north m", "sigma m", "detections"):
        victims.add_column(col, justify="right")
    for v in s["victims"]:
        victims.add_row(str(v["id"]), f"{v['enu_m'][0]:.2f}", f"{v['enu_m'][1]:.2f}", f"{v['sigma_m']:.2f}",
                        str(v["detections"]))
    parts = [head, anchors, robots, victims]
    if s.get("warnings"):
        parts.append(Text("warnings:\n" + "\n".join(s["warnings"][-5:]), style="yellow"))
    return Group(*parts)
