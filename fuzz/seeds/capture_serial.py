#!/usr/bin/env python3
"""Captures what plant-sim's simulated DAQ board sends on its pseudo-terminal.

Usage: capture_serial.py PLANT_SIM FORMAT SECONDS OUT [extra plant-sim args...]
Starts `plant-sim run --serial --serial-format FORMAT`, reads the port for SECONDS
(wall clock) and writes the raw bytes to OUT. The board streams without a host, so the
capture is Hello frames and the samples of a rig at rest and then hit by the pulse.
"""
import os, subprocess, sys, termios, time, tty, uuid

plant_sim, fmt, seconds, out = sys.argv[1], sys.argv[2], float(sys.argv[3]), sys.argv[4]
rig = "fuzzseed" + uuid.uuid4().hex[:8]
p = subprocess.Popen(
    [plant_sim, "run", "--rig", rig, "--serial", "--serial-format", fmt,
     "--onset", "0.01", "--duration", "2", *sys.argv[5:]],
    stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
try:
    port = p.stdout.readline().strip()
    fd = os.open(port, os.O_RDWR | os.O_NOCTTY)
    tty.setraw(fd)
    data = bytearray()
    end = time.monotonic() + seconds
    os.set_blocking(fd, False)
    while time.monotonic() < end:
        try:
            data += os.read(fd, 4096)
        except BlockingIOError:
            time.sleep(0.001)
    os.close(fd)
finally:
    p.terminate()
    p.wait(timeout=10)
with open(out, "wb") as f:
    f.write(data)
print(f"{out}: {len(data)} bytes from {port}")
