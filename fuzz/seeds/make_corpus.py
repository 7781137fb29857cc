#!/usr/bin/env python3
"""Builds the seed corpora fuzz/corpus/<target>/ from real data.

Usage (from the repository root, after `cargo build --release` and
`cargo build --release -p rig-control --example snapshot_seed`):
    python3 fuzz/seeds/make_corpus.py target/release
Captures plant-sim's board in both wire formats (clean, and with --serial-corrupt and
--serial-drop), makes a small recording with rigd + plant-sim + `rigctl record`, exports it
to CSV for a pulse file, prints the presets' configurations from `rigd --print-config`, and
encodes controller snapshots along a closed-loop session (examples/snapshot_seed.rs).
Each seed is prefixed with the byte(s) its target reads first (see fuzz_targets/*.rs).
"""
import csv, os, pathlib, subprocess, sys, tempfile

bin_dir = pathlib.Path(sys.argv[1]).resolve()
here = pathlib.Path(__file__).resolve().parent
corpus = here.parent / "corpus"
tmp = pathlib.Path(tempfile.mkdtemp(prefix="fuzzseed"))


def put(target, name, data):
    d = corpus / target
    d.mkdir(parents=True, exist_ok=True)
    (d / name).write_bytes(data)


def capture(fmt, extra, name):
    out = tmp / f"{name}.raw"
    subprocess.run([sys.executable, here / "capture_serial.py", bin_dir / "plant-sim", fmt,
                    "0.15", out, *extra], check=True)
    return out.read_bytes()


BAD = ["--serial-corrupt", "0.02", "--serial-drop", "0.1"]
for fmt, target, required in [("binary", "wire_binary", 0), ("ascii", "wire_ascii", 0x80)]:
    clean, bad = capture(fmt, [], fmt), capture(fmt, BAD, fmt + "_bad")
    # The start (Hello and the rig at rest), the pulse, and damaged stretches; the first
    # byte says where the stream is cut (0: all at once) and, for ASCII, bit 7 the policy.
    put(target, "start", bytes([0]) + clean[:2048])
    put(target, "pulse_cut", bytes([0x25 | required]) + clean[12000:14048])
    put(target, "damaged", bytes([0x11]) + bad[:2048])
    put(target, "damaged_cut", bytes([0x07 | required]) + bad[16000:18048])

# Presets (Table 5.1): rigd's defaults are nylon-12v; the others differ in [rig] only.
PRESETS = {
    "nylon-12v": (936.6, 483.3, 0.045, 0.034),
    "nylon-18v": (1073.0, 483.3, 0.039, 0.034),
    "titanium-12v": (1374.0, 922.9, 0.072, 0.064),
    "titanium-18v": (1556.0, 922.9, 0.030, 0.064),
}
default = subprocess.run([bin_dir / "rigd", "--print-config"], check=True,
                         capture_output=True, text=True).stdout
for name, (k_on, k_off, z_on, z_off) in PRESETS.items():
    text = default
    for key, value in [("preset", f'"{name}"'), ("k_on_npm", k_on), ("k_off_npm", k_off),
                       ("zeta_on", z_on), ("zeta_off", z_off)]:
        line = next(l for l in text.splitlines() if l.startswith(f"{key} = "))
        text = text.replace(line, f"{key} = {value}", 1)
    # Input::Toml is variant 0 of the target's `arbitrary` enum: a zero u32 tag first.
    put("config", name, bytes(4) + text.encode())

rec = tmp / "rec.mcap"
subprocess.run([here / "record.sh", bin_dir, rec], check=True)
data = rec.read_bytes()
put("mcap_reader", "recording", data)
put("mcap_reader", "recording_cut", data[: len(data) * 2 // 3])  # a killed recorder

subprocess.run([bin_dir / "rigctl", "export", rec, "--csv", tmp / "csv"], check=True,
               capture_output=True)
with open(tmp / "csv" / "accel.csv") as f:
    rows = [(int(r["t_ns"]) * 1e-9, float(r["base_accel_mps2"])) for r in csv.DictReader(f)]
text = "t_s,base_accel_mps2\n" + "".join(f"{t:.6f},{a}\n" for t, a in rows)
put("pulse_csv", "recorded_base", bytes([0]) + text.encode())
# Controller snapshots at the first sample of each stage of a session. The target reads a
# mode byte (0: the bytes as they are, 1: their CRC made right) and a u16 length first.
snaps = tmp / "snapshots"
subprocess.run([bin_dir / "examples" / "snapshot_seed", snaps], check=True, capture_output=True)
for f in sorted(snaps.iterdir()):
    data = f.read_bytes()
    put("snapshot", f"real_{f.name}", bytes([0]) + len(data).to_bytes(2, "little") + data)
print(f"corpus in {corpus}")
