"""The service's log format: journald priority prefixes under systemd, JSON lines, rate limits."""

import io
import json
import logging

from rovernav.service import logs


def _logger(monkeypatch, fmt, systemd, interval=5.0, clock=None):
    if systemd:
        monkeypatch.setenv("JOURNAL_STREAM", "8:12345")
    else:
        monkeypatch.delenv("JOURNAL_STREAM", raising=False)
        monkeypatch.delenv("INVOCATION_ID", raising=False)
    buf = io.StringIO()
    h = logs.setup("DEBUG", fmt, stream=buf, interval_s=interval)
    if clock is not None:
        for f in h.filters:
            f.clock = clock
    return logging.getLogger("rovernav.test"), buf


def test_journal_priorities_under_systemd(monkeypatch):
    log, buf = _logger(monkeypatch, "text", systemd=True)
    log.error("e"); log.warning("w"); log.info("i"); log.debug("d")
    lines = buf.getvalue().splitlines()
    assert [ln[:3] for ln in lines] == ["<3>", "<4>", "<6>", "<7>"]
    assert lines[1] == "<4>WARNING rovernav.test: w"             # journald stamps the time itself


def test_text_without_systemd_has_a_time_and_no_prefix(monkeypatch):
    log, buf = _logger(monkeypatch, "text", systemd=False)
    log.info("hello %s", "there")
    line = buf.getvalue().strip()
    assert not line.startswith("<") and line.endswith("INFO rovernav.test: hello there") and line[:4].isdigit()


def test_json_lines_carry_the_fields(monkeypatch):
    log, buf = _logger(monkeypatch, "json", systemd=False)
    log.warning("plan: %.1f m", 12.34, extra={"fields": {"event": "plan", "length_m": 12.34}})
    rec = json.loads(buf.getvalue())
    assert rec["level"] == "warning" and rec["msg"] == "plan: 12.3 m" and rec["length_m"] == 12.34
    assert rec["logger"] == "rovernav.test" and isinstance(rec["t"], float)


def test_repeats_are_rate_limited_and_counted(monkeypatch):
    now = [0.0]
    log, buf = _logger(monkeypatch, "text", systemd=True, interval=5.0, clock=lambda: now[0])
    for k in range(50):                                    # one per 0.1 s for 5 s: one line
        now[0] = 0.1 * k
        log.warning("dropped inputs: %d", k)
    log.warning("another message")                         # another template: not held back
    now[0] = 5.5
    log.warning("dropped inputs: %d", 99)
    lines = buf.getvalue().splitlines()
    assert lines == ["<4>WARNING rovernav.test: dropped inputs: 0", "<4>WARNING rovernav.test: another message",
                     "<4>WARNING rovernav.test: dropped inputs: 99 (49 similar suppressed)"]
    # explicit keys keep distinct events apart even with one template
    log.info("%s -> %s", "a", "b", extra={"key": ("state", "a", "b")})
    log.info("%s -> %s", "b", "c", extra={"key": ("state", "b", "c")})
    assert buf.getvalue().splitlines()[-2:] == ["<6>INFO rovernav.test: a -> b", "<6>INFO rovernav.test: b -> c"]
