"""``soft-arm-bag-info BAG [BAG …] [--json]``: what a bag holds, in one command.

Per topic: type, message count, first and last stamp (simulation time, s; the recorder's
and foreign ``/diagnostics`` may be stamped in wall time) and log time (the DDS receive
time at the recorder), the rate in log time and, for stamped topics, in simulation time.
Per run: the duration in simulation time (the ``joint_states`` stamps), the states lost
(gaps in the ``joint_states`` stamps, counted by :class:`~soft_arm_sim.io.gaps.GapCounter`,
the recorder's own rule), whether the recorder closed the bag cleanly (:func:`close_state`),
the provenance (experiment, overrides, git commit, host, command line) and the simulator's
final ``/diagnostics`` (diverged, stop reason; stopped early: :func:`~.loop.run_failure`,
the rule ``soft-arm-analyze`` applies).

No message is decoded but the ``/diagnostics`` (≈ 3 per second): counts, times and stamps
come from :func:`~soft_arm_sim.io.bag_scan.scan` (the MCAP indexes and the stamps' bytes).
Measured times: docs/bags.md.
"""
from __future__ import annotations

import argparse
import json
import sys
import warnings
from datetime import datetime, timezone
from pathlib import Path

import numpy as np
import yaml

from soft_arm_control.analysis.loop import last_diagnostics, run_failure
from soft_arm_sim.io import bagio, provenance
from soft_arm_sim.io import topics as T
from soft_arm_sim.io.bag_scan import scan
from soft_arm_sim.io.gaps import GapCounter

STATE_TOPICS = (T.JOINT_STATES, T.GROUND_TRUTH, T.CLOCK)   # the run's time: the first present
SIM_KEYS = ('diverged', 'stop_reason', 'states_published', 'states_planned', 'sim_time_s')


def summary(path) -> dict:
    """The summary of the bag at ``path`` (see the module docstring) as a JSON-able dict."""
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f'no bag at {path}')
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter('always')
        topics, files, found = scan(path, all_stamps=STATE_TOPICS, keep=(T.DIAGNOSTICS,))
    state = next((t for t in STATE_TOPICS if t in topics and topics[t].count), None)
    stamps = topics[state].stamps() if state else np.zeros(0, np.int64)
    gaps = GapCounter()
    for s in stamps.tolist():
        gaps.add(s if s >= 0 else None)
    first = min((e.first_log_ns for e in topics.values() if e.count), default=None)
    last = max((e.last_log_ns for e in topics.values() if e.count), default=None)
    valid = stamps[stamps >= 0]
    diag, said = _last_statuses(topics[T.DIAGNOSTICS].raws if T.DIAGNOSTICS in topics else [])
    sim = diag.get('simulator', {})
    diverged, failure = run_failure(sim, np.unique(valid), gaps.period)
    prov = provenance.read_metadata(path)
    return {
        'bag': str(path),
        'files': files,
        'size_bytes': sum(Path(f).stat().st_size for f in files),
        'messages': sum(e.count for e in topics.values()),
        'log_start': _iso(first), 'log_end': _iso(last),
        'log_start_ns': first, 'log_end_ns': last,
        'log_duration_s': (last - first) * 1e-9 if first is not None else None,
        'time_topic': state,
        'sim_start_s': valid.min() * 1e-9 if len(valid) else None,
        'sim_end_s': valid.max() * 1e-9 if len(valid) else None,
        'duration_s': (valid.max() - valid.min()) * 1e-9 if len(valid) else None,
        'states': {**gaps.figures(), 'period_s': gaps.period * 1e-9 if gaps.period else None},
        'topics': {t: _topic(e) for t, e in topics.items()},
        **close_state(path, found, [str(w.message) for w in caught]),
        'provenance': _provenance(prov),
        'simulator': {**{k: sim.get(k) for k in SIM_KEYS}, 'message': said.get('simulator'),
                      'failure': failure} if sim else None,
        'diverged': diverged,
    }


def _topic(e) -> dict:
    span_log = (e.last_log_ns - e.first_log_ns) * 1e-9 if e.count else 0.0
    stamped = e.first_stamp_ns is not None and e.last_stamp_ns is not None
    span_sim = (e.last_stamp_ns - e.first_stamp_ns) * 1e-9 if stamped else 0.0
    return {'type': e.msgtype, 'count': e.count,
            'first_stamp_s': e.first_stamp_ns * 1e-9 if e.first_stamp_ns is not None else None,
            'last_stamp_s': e.last_stamp_ns * 1e-9 if e.last_stamp_ns is not None else None,
            'first_log_ns': e.first_log_ns, 'last_log_ns': e.last_log_ns,
            'rate_hz': (e.count - 1) / span_log if span_log > 0 else None,
            'rate_sim_hz': (e.count - 1) / span_sim if span_sim > 0 else None}


def _last_statuses(raws: list) -> tuple[dict, dict]:
    """({status name: {key: value}} of the last DiagnosticArray per status (log order),
    values parsed (:func:`~.loop.last_diagnostics`), {status name: its message text})."""
    text, messages = {}, {}
    for _, raw in sorted(raws, key=lambda r: r[0]):
        try:
            msg = bagio.deserialize(raw, T.TYPES[T.DIAGNOSTICS])
        except Exception:  # noqa: BLE001 - a foreign or broken message is no status
            continue
        for st in msg.status:
            text[st.name] = {kv.key: kv.value for kv in st.values}
            messages[st.name] = st.message
    return last_diagnostics(text), messages


def close_state(path: Path, found: list[str], warned: list[str]) -> dict:
    """``closed_cleanly`` and why not (``close_problems``): no ``metadata.yaml``, a segment
    left open (the recorder killed: its folder ``<run>_N/`` stays), a listed segment
    missing or unreadable, the recorder's write failure, or a metadata whose recorder
    account (written as the bag closes) does not match its own message count."""
    problems = list(warned)
    base = path if path.is_dir() else path.parent
    meta = base / 'metadata.yaml'
    info = {}
    if path.is_dir():
        try:
            info = yaml.load(meta.read_text(), Loader=getattr(yaml, 'CSafeLoader', yaml.SafeLoader)
                             )['rosbag2_bagfile_information']
        except (OSError, yaml.YAMLError, KeyError, TypeError):
            problems.append('no readable metadata.yaml: the recorder closed no segment')
        listed = {str(base / Path(p).name) for p in info.get('relative_file_paths') or []}
        problems += [f'segment {Path(f).relative_to(base)} was never closed (the recorder '
                     'was stopped hard)' for f in found if f not in listed]
        problems += [f'segment {Path(f).name} listed in metadata.yaml is missing'
                     for f in sorted(listed) if not Path(f).exists()]
    rec = provenance.read_recorder_status(path)
    if rec.get('write_failed'):
        problems.append(f'writing failed: {rec["write_failed"]} '
                        f'({rec.get("messages_dropped_after_failure", 0)} messages dropped)')
    if rec and info and rec.get('messages_written') != info.get('message_count'):
        problems.append(f'the recorder\'s last account ({rec.get("messages_written")} '
                        f'messages) is not the metadata\'s ({info.get("message_count")}): '
                        'it did not close the bag')
    return {'closed_cleanly': not problems, 'close_problems': problems,
            'recorder': {k: rec.get(k) for k in ('messages_written', 'write_failed', 'lost')}
            if rec else None}


def _provenance(prov: dict) -> dict:
    over = (prov.get('config') or {}).get('overrides')
    if over is None:
        over = [o for o in (prov.get('recorder_params') or {}).get('overrides', []) if o]
    return {'experiment': prov.get('experiment'), 'overrides': over,
            'git_commit': prov.get('git_commit'), 'host': prov.get('hostname'),
            'command_line': prov.get('command_line'), 'start_time': prov.get('start_time')}


def _iso(ns: int | None) -> str | None:
    if ns is None:
        return None
    return datetime.fromtimestamp(ns * 1e-9, timezone.utc).isoformat(timespec='milliseconds')


def _f(v, fmt: str = '.3f') -> str:
    return '-' if v is None else format(v, fmt)


def text(s: dict) -> str:
    """The summary as text, one fact a line, then a table of the topics."""
    p, st, sim = s['provenance'], s['states'], s['simulator']
    lines = [
        f'bag:         {s["bag"]} ({len(s["files"])} segment(s), {s["size_bytes"] / 2**20:.1f} MiB,'
        f' {s["messages"]} messages)',
        f'experiment:  {p["experiment"] or "-"}; overrides: {p["overrides"] or "none"}',
        f'provenance:  git {p["git_commit"] or "-"}, host {p["host"] or "-"}, '
        f'started {p["start_time"] or "-"}',
        f'command:     {" ".join(p["command_line"] or []) or "-"}',
        f'log time:    {s["log_start"]} to {s["log_end"]} ({_f(s["log_duration_s"])} s)',
        f'sim time:    {_f(s["sim_start_s"])} to {_f(s["sim_end_s"])} s: duration '
        f'{_f(s["duration_s"])} s (stamps of {s["time_topic"] or "nothing"})',
        f'states:      {st["received"]} every {_f(st["period_s"] and st["period_s"] * 1e3)} ms; '
        f'lost {st["lost"]} in {st["gaps"]} gap(s) (longest {_f(st["longest_gap_s"])} s), '
        f'{st["out_of_order"]} repeated or out of order',
        'closed:      ' + ('cleanly' if s['closed_cleanly'] else
                           'NOT cleanly: ' + '; '.join(s['close_problems'])),
        'simulator:   ' + _simulator_line(s),
        '',
        f'{"topic":26} {"type":36} {"count":>8} {"stamps (s)":>23} {"log (s from start)":>19}'
        f' {"rate Hz":>8} {"sim Hz":>8}']
    t0 = s['log_start_ns'] or 0
    for name, t in s['topics'].items():
        rel = lambda ns: None if ns is None else (ns - t0) * 1e-9   # noqa: E731
        lines.append(f'{name:26} {t["type"]:36} {t["count"]:>8} '
                     f'{_f(t["first_stamp_s"]):>11} {_f(t["last_stamp_s"]):>11} '
                     f'{_f(rel(t["first_log_ns"])):>9} {_f(rel(t["last_log_ns"])):>9} '
                     f'{_f(t["rate_hz"], ".1f"):>8} {_f(t["rate_sim_hz"], ".1f"):>8}')
    return '\n'.join(lines)


def _simulator_line(s: dict) -> str:
    sim = s['simulator']
    if sim is None:
        return 'no /diagnostics of the simulator in the bag'
    if s['diverged'] or sim['failure']:
        return ('DIVERGED: ' if s['diverged'] else 'FAILED: ') + (sim['failure'] or '')
    planned = f' of {sim["states_planned"]}' if sim['states_planned'] else ''
    return (f'{sim["states_published"]}{planned} states published; '
            + (f'stopped: {sim["stop_reason"]}' if sim['stop_reason'] else
               f'no stop reason in its last status ({sim["message"]!r})'))


def main(argv=None) -> int:
    """``soft-arm-bag-info``: exit 0, 1 if a bag is missing or holds no readable segment."""
    ap = argparse.ArgumentParser(prog='soft-arm-bag-info', description=__doc__.split('\n')[0])
    ap.add_argument('bags', nargs='+', metavar='BAG', help='bag folder or .mcap/.db3 file')
    ap.add_argument('--json', action='store_true', help='one JSON object {BAG: summary}')
    a = ap.parse_args(argv)
    out, code = {}, 0
    for bag in a.bags:
        try:
            out[bag] = s = summary(bag)
        except FileNotFoundError as exc:
            print(f'soft-arm-bag-info: {exc}', file=sys.stderr)
            code = 1
            continue
        if not s['files']:
            print(f'soft-arm-bag-info: {bag}: no readable segment', file=sys.stderr)
            code = 1
        if not a.json:
            print(text(s) + ('\n' if bag != a.bags[-1] else ''))
    if a.json:
        print(json.dumps(out, indent=2))
    return code


if __name__ == '__main__':
    sys.exit(main())
