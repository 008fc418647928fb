"""Render a recording (``--record FILE.mcap``) as a picture: the map, the path driven (``/tf``),
the global paths (``/path``), the tracks seen (``/tracks``) and the status log (``/status``).

    python -m rovernav.recording FILE.mcap [--out FILE.png]

Reads the MCAP with the ``mcap`` reader and decodes the protobuf channels from the schemas the
file carries (no generated code), as any third-party tool would.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np


def read(path: str | Path) -> dict:
    """{topic: [(log_time_s, message), ...]} for the protobuf channels of a recording."""
    from google.protobuf import descriptor_pb2, descriptor_pool, message_factory
    from mcap.reader import make_reader
    out: dict[str, list] = {}
    classes: dict[int, object] = {}
    with open(path, "rb") as f:
        for schema, channel, message in make_reader(f).iter_messages():
            if channel.message_encoding != "protobuf" or schema is None:
                continue
            cls = classes.get(schema.id)
            if cls is None:
                fds = descriptor_pb2.FileDescriptorSet.FromString(schema.data)
                pool = descriptor_pool.DescriptorPool()
                for fd in fds.file:
                    pool.Add(fd)
                cls = classes[schema.id] = message_factory.GetMessageClass(pool.FindMessageTypeByName(schema.name))
            out.setdefault(channel.topic, []).append((message.log_time / 1e9, cls.FromString(message.data)))
    return out


def plot(path: str | Path, out: str | Path) -> Path:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    rec = read(path)
    fig, ax = plt.subplots(figsize=(7, 7))
    if rec.get("/map"):
        g = rec["/map"][-1][1]
        h = len(g.data) // g.row_stride
        occ = np.frombuffer(g.data, np.uint8).reshape(h, g.column_count)
        x0, y0, cs = g.pose.position.x, g.pose.position.y, g.cell_size.x
        ax.imshow(occ, origin="lower", cmap="Greys", vmin=0, vmax=140,
                  extent=(x0, x0 + g.column_count * cs, y0, y0 + h * cs))
    for i, (_, upd) in enumerate(rec.get("/path", [])):
        pts = np.array([(p.x, p.y) for p in upd.entities[0].lines[0].points])
        ax.plot(pts[:, 0], pts[:, 1], "--", color="tab:orange", lw=1.2, label="global path" if i == 0 else None)
    for i, (_, upd) in enumerate(rec.get("/tracks", [])[::10]):
        for c in upd.entities[0].cylinders:
            if c.color.a > 0.5:                      # the track itself, not its predictions
                ax.add_patch(plt.Circle((c.pose.position.x, c.pose.position.y), c.size.x / 2, color="tab:red",
                                        alpha=0.15, lw=0))
    tf = rec.get("/tf", [])
    if tf:
        xy = np.array([(m.translation.x, m.translation.y) for _, m in tf])
        ax.plot(xy[:, 0], xy[:, 1], "-", color="tab:blue", lw=2, label="rover (/tf)")
        ax.plot(*xy[0], "g^", ms=9, label="start")
    ax.plot([], [], "o", color="tab:red", alpha=0.3, label="tracks (every 10th update)")
    status = [m.message for _, m in rec.get("/status", [])]
    t_end = tf[-1][0] if tf else 0.0
    ax.set_title(f"{Path(path).name}: {t_end:.1f} s recorded; last status: {status[-1] if status else '-'}",
                 fontsize=9)
    ax.set_xlabel("x (m, east)")
    ax.set_ylabel("y (m, north)")
    ax.legend(loc="upper left", fontsize=8)
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=100, bbox_inches="tight")
    plt.close(fig)
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m rovernav.recording", description=__doc__.split("\n")[0])
    ap.add_argument("mcap")
    ap.add_argument("--out", default=None, help="PNG to write (default: next to the recording)")
    a = ap.parse_args(argv)
    out = plot(a.mcap, a.out or Path(a.mcap).with_suffix(".png"))
    print(out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
