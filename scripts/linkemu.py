#!/usr/bin/env python3
"""A network link emulator between two network namespaces, for scripts/hosts.

It creates one TUN device in each namespace and carries every IP packet between them, with
netem's parameters: a delay, a jitter (uniform within +-jitter, as netem's default) and a
random loss, each direction on its own. Packets leave in the order they came (a jitter that
never reorders, as one path would; netem reorders when the jitter exceeds the packet spacing).

Why not `tc qdisc ... netem`: a kernel built without sch_netem (CONFIG_NET_SCH_NETEM unset, as
on the machine skyclock's CI runs on) refuses it. This emulator needs only TUN.

The parameters are read from --control (JSON: delay_ms, jitter_ms, loss), and re-read whenever
that file changes, so a running link can be impaired and healed. Counts are written to --stats
(JSON) every second and at exit. Stops on SIGTERM or SIGINT.

Usage: linkemu.py --ns-a PATH --dev-a NAME --ns-b PATH --dev-b NAME --control FILE
                  --stats FILE [--seed N]
"""

import argparse
import ctypes
import fcntl
import heapq
import json
import os
import random
import select
import signal
import struct
import sys
import time

CLONE_NEWNET = 0x40000000
TUNSETIFF = 0x400454CA
IFF_TUN = 0x0001
IFF_NO_PI = 0x1000
MAX_PACKET = 65535

libc = ctypes.CDLL(None, use_errno=True)


def enter_netns(path):
    """Moves this (single-threaded) process into the network namespace at `path`."""
    fd = os.open(path, os.O_RDONLY)
    try:
        if libc.setns(fd, CLONE_NEWNET) != 0:
            err = ctypes.get_errno()
            raise OSError(err, f"setns({path}): {os.strerror(err)}")
    finally:
        os.close(fd)


def open_tun(name):
    """Creates TUN device `name` in the current network namespace; returns its fd."""
    fd = os.open("/dev/net/tun", os.O_RDWR)
    fcntl.ioctl(fd, TUNSETIFF, struct.pack("16sH", name.encode(), IFF_TUN | IFF_NO_PI))
    os.set_blocking(fd, False)
    return fd


class Params:
    """The impairment, re-read from the control file when it changes."""

    def __init__(self, path):
        self.path = path
        self.mtime = None
        self.delay_s = 0.0
        self.jitter_s = 0.0
        self.loss = 0.0

    def refresh(self):
        try:
            mtime = os.stat(self.path).st_mtime_ns
        except FileNotFoundError:
            return
        if mtime == self.mtime:
            return
        self.mtime = mtime
        with open(self.path) as f:
            p = json.load(f)
        delay, jitter, loss = float(p["delay_ms"]), float(p["jitter_ms"]), float(p["loss"])
        if delay < 0 or jitter < 0 or jitter > delay or not 0 <= loss < 1:
            print(f"linkemu: refused {p}: need 0 <= jitter_ms <= delay_ms, 0 <= loss < 1",
                  file=sys.stderr)
            return
        self.delay_s, self.jitter_s, self.loss = delay / 1e3, jitter / 1e3, loss
        print(f"linkemu: delay {delay} ms, jitter {jitter} ms, loss {loss * 100:g} %",
              file=sys.stderr, flush=True)


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--ns-a", required=True)
    ap.add_argument("--dev-a", required=True)
    ap.add_argument("--ns-b", required=True)
    ap.add_argument("--dev-b", required=True)
    ap.add_argument("--control", required=True)
    ap.add_argument("--stats", required=True)
    ap.add_argument("--seed", type=int, default=1)
    args = ap.parse_args()

    enter_netns(args.ns_a)
    fd_a = open_tun(args.dev_a)
    enter_netns(args.ns_b)
    fd_b = open_tun(args.dev_b)
    other = {fd_a: fd_b, fd_b: fd_a}
    direction = {fd_a: "a_to_b", fd_b: "b_to_a"}
    counts = {d: {"packets": 0, "bytes": 0, "dropped": 0, "write_errors": 0}
              for d in direction.values()}
    params = Params(args.control)
    params.refresh()
    rng = random.Random(args.seed)
    queue = []  # (departure, n, out fd, packet, direction)
    last_departure = {fd_a: 0.0, fd_b: 0.0}
    n = 0
    running = [True]

    def stop(*_):
        running[0] = False

    signal.signal(signal.SIGTERM, stop)
    signal.signal(signal.SIGINT, stop)

    def write_stats():
        tmp = args.stats + ".tmp"
        with open(tmp, "w") as f:
            json.dump({"delay_ms": params.delay_s * 1e3, "jitter_ms": params.jitter_s * 1e3,
                       "loss": params.loss, **counts}, f)
        os.replace(tmp, args.stats)

    print("linkemu: up", file=sys.stderr, flush=True)
    next_housekeeping = time.monotonic()
    while running[0]:
        now = time.monotonic()
        if now >= next_housekeeping:
            params.refresh()
            write_stats()
            next_housekeeping = now + 1.0
        timeout = 0.1 if not queue else max(0.0, min(0.1, queue[0][0] - now))
        try:
            ready, _, _ = select.select([fd_a, fd_b], [], [], timeout)
        except InterruptedError:
            continue
        now = time.monotonic()
        for fd in ready:
            out, d = other[fd], direction[fd]
            for _ in range(256):
                try:
                    packet = os.read(fd, MAX_PACKET)
                except BlockingIOError:
                    break
                if params.loss > 0 and rng.random() < params.loss:
                    counts[d]["dropped"] += 1
                    continue
                delay = params.delay_s
                if params.jitter_s > 0:
                    delay += rng.uniform(-params.jitter_s, params.jitter_s)
                departure = max(now + delay, last_departure[out])
                last_departure[out] = departure
                n += 1
                heapq.heappush(queue, (departure, n, out, packet, d))
        while queue and queue[0][0] <= now:
            _, _, out, packet, d = heapq.heappop(queue)
            try:
                os.write(out, packet)
                counts[d]["packets"] += 1
                counts[d]["bytes"] += len(packet)
            except OSError:
                counts[d]["write_errors"] += 1
    write_stats()


if __name__ == "__main__":
    main()
