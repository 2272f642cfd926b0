"""The generated C codec (`make ecu-c`, `can_dbc/generate_c.py`) against the Python codec.

A small C harness, generated here from the DBC, is compiled with the system C compiler together
with cantools' generated `selector_bench.c` and the hand-written `e2e.c`; it reads one command a
line on stdin and answers one line each (one subprocess for all of them):

    J HEX                   plain CRC-8 SAE J1850 of the bytes
    C DATA_ID HEX           e2e_crc8 (data ID, then bytes 1..)
    U FRAME_ID HEX          unpack: raw values | physical values | in range, every signal in DBC order
    P FRAME_ID COUNTER V..  encode the physical payload values, pack, e2e_protect: the frame in hex
    R DATA_ID COUNTER HEX   e2e_protect of a frame: the frame in hex
    K MAX_DELTA             e2e_checker_init
    E DATA_ID HEX           e2e_check of a frame
    N COUNTER CRC_OK        e2e_check_counter

Two builds: the ECU node's (what `make ecu-c` writes: unpack for what it receives, pack for what
it sends) and the one with every message both ways (--all-nodes). Every frame the C side packs
must be byte for byte the Python codec's (CRC and counter included), every frame the Python codec
packs must unpack in C to the same raw and physical values. The E2E helpers are also checked against
autosar-e2e (an independent AUTOSAR E2E Profile 11, data ID mode BOTH): the CRC and frame
e2e_protect writes, and e2e_check's ERROR exactly where autosar-e2e's check fails.
"""

from __future__ import annotations

import os
import random
import re
import shutil
import subprocess
import sys
from pathlib import Path

import can
import e2e  # autosar-e2e
import pytest
from cantools.database.can.c_source import camel_to_snake_case

from can_dbc import generate_c
from can_dbc.codec import Codec, RejectReason
from can_dbc.e2e import E2EChecker, E2EStatus, crc8_sae_j1850, e2e_crc

CODEC = Codec()
DB = "selector_bench"
SAMPLES = 1500  # random frames per message and direction
CC = os.environ.get("CC") or shutil.which("cc") or shutil.which("gcc")


def _c_name(*parts: str) -> str:
    return "_".join([DB, *(camel_to_snake_case(p) for p in parts)])


def _directions(node: str | None) -> dict[str, tuple[bool, bool]]:
    """message -> (C packs it, C unpacks it) in a build for `node` (None: every message)."""
    out = {}
    for name in CODEC.message_names():
        msg = CODEC.db.get_message_by_name(name)
        packs = node is None or node in msg.senders
        unpacks = node is None or any(node in s.receivers for s in msg.signals)
        out[name] = (packs, unpacks)
    return out


def _harness_source(node: str | None) -> str:
    funcs, unpack_cases, pack_cases = [], [], []
    for name, (packs, unpacks) in _directions(node).items():
        msg = CODEC.db.get_message_by_name(name)
        struct = f"struct {_c_name(name)}_t"
        fid = f"0x{msg.frame_id:03X}u"
        if unpacks:
            body = [f"static void unpack_{msg.frame_id:x}(const uint8_t *d, size_t n)", "{",
                    f"    {struct} s;", f"    int rc = {_c_name(name)}_unpack(&s, d, n);",
                    '    if (rc != 0) { printf("ERR %d\\n", rc); return; }']
            fields = [camel_to_snake_case(s.name) for s in msg.signals]
            body += [f'    printf(" %lld", (long long)s.{f});' for f in fields]
            body.append('    printf(" |");')
            body += [f'    printf(" %.17g", {_c_name(name, s.name)}_decode(s.{camel_to_snake_case(s.name)}));'
                     for s in msg.signals]
            body.append('    printf(" |");')
            body += [f'    printf(" %d", (int){_c_name(name, s.name)}_is_in_range(s.{camel_to_snake_case(s.name)}));'
                     for s in msg.signals]
            body += ['    printf("\\n");', "}"]
            funcs.append("\n".join(body))
            unpack_cases.append(f"        case {fid}: unpack_{msg.frame_id:x}(d, n); break;")
        if packs:
            payload = CODEC.signal_names(name)
            body = [f"static void pack_{msg.frame_id:x}(unsigned counter, char **v)", "{",
                    f"    {struct} s;", "    uint8_t d[8];", f"    {_c_name(name)}_init(&s);"]
            for i, sig in enumerate(payload):
                field = camel_to_snake_case(sig)
                body.append(f"    s.{field} = {_c_name(name, sig)}_encode(strtod(v[{i}], NULL));")
                body.append(f'    if (!{_c_name(name, sig)}_is_in_range(s.{field})) {{ printf("RANGE {sig}\\n"); return; }}')
            body += [f"    if ({_c_name(name)}_pack(d, &s, sizeof d) != 8) {{ printf(\"ERR pack\\n\"); return; }}",
                     f"    if (e2e_protect(d, sizeof d, 0x{CODEC.data_id(name):04X}u, (uint8_t)counter) != 0) "
                     '{ printf("ERR protect\\n"); return; }',
                     "    put_hex(d, sizeof d);", "}"]
            funcs.append("\n".join(body))
            pack_cases.append(f"        case {fid}: pack_{msg.frame_id:x}(counter, &tok[3]); break;")
    return "\n".join([
        "#include <stdio.h>", "#include <stdlib.h>", "#include <string.h>",
        f'#include "{DB}.h"', '#include "e2e.h"', "",
        "static size_t get_hex(const char *hex, uint8_t *out, size_t max)",
        "{",
        "    size_t n = 0;",
        "    while (hex[0] && hex[1] && n < max) { unsigned b; sscanf(hex, \"%2x\", &b); out[n++] = (uint8_t)b; hex += 2; }",
        "    return n;",
        "}",
        "static void put_hex(const uint8_t *d, size_t n)",
        "{",
        "    for (size_t i = 0; i < n; i++) printf(\"%02X\", d[i]);",
        "    printf(\"\\n\");",
        "}",
        *funcs,
        "int main(void)",
        "{",
        "    static char line[4096];",
        "    e2e_checker_t checker;",
        "    e2e_checker_init(&checker, 1u);",
        "    while (fgets(line, sizeof line, stdin)) {",
        "        char *tok[32];",
        "        int nt = 0;",
        "        for (char *t = strtok(line, \" \\n\"); t && nt < 32; t = strtok(NULL, \" \\n\")) tok[nt++] = t;",
        "        if (nt == 0) continue;",
        "        uint8_t d[64];",
        "        size_t n;",
        "        switch (tok[0][0]) {",
        "        case 'J': n = get_hex(tok[1], d, sizeof d);",
        "            printf(\"%02X\\n\", e2e_crc8_sae_j1850(d, n, E2E_CRC8_INIT, E2E_CRC8_XOR_OUT)); break;",
        "        case 'C': n = get_hex(tok[2], d, sizeof d);",
        "            printf(\"%02X\\n\", e2e_crc8((uint16_t)strtoul(tok[1], NULL, 0), d, n)); break;",
        "        case 'U': n = get_hex(tok[2], d, sizeof d);",
        "            switch (strtoul(tok[1], NULL, 0)) {",
        *unpack_cases,
        "        default: printf(\"NONE\\n\");",
        "        } break;",
        "        case 'P': {",
        "            unsigned counter = (unsigned)strtoul(tok[2], NULL, 0);",
        "            switch (strtoul(tok[1], NULL, 0)) {",
        *pack_cases,
        "            default: printf(\"NONE\\n\");",
        "            } break; }",
        "        case 'R': n = get_hex(tok[3], d, sizeof d);",
        "            if (e2e_protect(d, n, (uint16_t)strtoul(tok[1], NULL, 0), (uint8_t)strtoul(tok[2], NULL, 0)) != 0)",
        "                printf(\"ERR protect\\n\");",
        "            else put_hex(d, n);",
        "            break;",
        "        case 'K': e2e_checker_init(&checker, (uint8_t)strtoul(tok[1], NULL, 0)); printf(\"OK\\n\"); break;",
        "        case 'E': n = get_hex(tok[2], d, sizeof d);",
        "            printf(\"%d\\n\", (int)e2e_check(&checker, (uint16_t)strtoul(tok[1], NULL, 0), d, n)); break;",
        "        case 'N': printf(\"%d\\n\", (int)e2e_check_counter(&checker, (uint8_t)strtoul(tok[1], NULL, 0),",
        "                                                        strtoul(tok[2], NULL, 0) != 0)); break;",
        "        default: printf(\"?\\n\");",
        "        }",
        "    }",
        "    return 0;",
        "}",
        "",
    ])


class Harness:
    def __init__(self, exe: Path, node: str | None):
        self.exe = exe
        self.node = node
        self.directions = _directions(node)

    def run(self, commands: list[str]) -> list[str]:
        done = subprocess.run([str(self.exe)], input="\n".join(commands) + "\n", capture_output=True, text=True,
                              timeout=30)
        assert done.returncode == 0, done.stderr
        out = done.stdout.splitlines()
        assert len(out) == len(commands)
        return out


def _build(tmp: Path, node: str | None) -> Harness:
    if CC is None:
        pytest.skip("no C compiler (cc/gcc, or $CC) on this machine: the C codec is not compiled here")
    result = generate_c.generate(tmp, node=node)
    (tmp / "harness.c").write_text(_harness_source(node))
    exe = tmp / "harness"
    cmd = [CC, "-std=c99", "-O1", "-Wall", "-Wextra", "-Werror", "-o", str(exe), str(tmp / "harness.c"),
           *map(str, result.sources), "-lm"]
    done = subprocess.run(cmd, capture_output=True, text=True, cwd=tmp)
    assert done.returncode == 0, f"{' '.join(cmd)}\n{done.stderr}"
    return Harness(exe, node)


@pytest.fixture(scope="module")
def ecu_build(tmp_path_factory) -> Harness:
    return _build(tmp_path_factory.mktemp("ecu_c"), generate_c.DEFAULT_NODE)


@pytest.fixture(scope="module")
def all_build(tmp_path_factory) -> Harness:
    return _build(tmp_path_factory.mktemp("ecu_c_all"), None)


def _random_signals(rng: random.Random, name: str, on_grid: bool) -> dict[str, float | int]:
    """Random valid payload values: raw steps in range (bounds included now and then), or
    (not on_grid) any float in the range for the scaled signals."""
    msg = CODEC.db.get_message_by_name(name)
    values = {}
    for sig_name in CODEC.signal_names(name):
        sig = msg.get_signal_by_name(sig_name)
        lo, hi = sorted(round((b - sig.offset) / sig.scale) for b in (sig.minimum, sig.maximum))
        integer = sig.scale == 1 and sig.offset == 0
        if not on_grid and not integer:
            values[sig_name] = rng.uniform(sig.minimum, sig.maximum)
            continue
        pick = rng.random()
        raw = lo if pick < 0.05 else hi if pick < 0.1 else rng.randint(lo, hi)
        values[sig_name] = int(raw) if integer else sig.conversion.raw_to_scaled(raw, decode_choices=False)
    return values


def _check_python_to_c(h: Harness, rng: random.Random, samples: int) -> int:
    commands, expected = [], []
    for name, (_, unpacks) in h.directions.items():
        if not unpacks:
            continue
        dbc_msg = CODEC.db.get_message_by_name(name)
        for _ in range(samples):
            msg = CODEC.encode(name, _random_signals(rng, name, on_grid=True), counter=rng.randrange(15))
            data = bytes(msg.data)
            raw = dbc_msg.decode(data, decode_choices=False, scaling=False)
            phys = dbc_msg.decode(data, decode_choices=False, scaling=True)
            commands.append(f"U 0x{msg.arbitration_id:X} {data.hex()}")
            expected.append((name, data, [raw[s.name] for s in dbc_msg.signals],
                             [phys[s.name] for s in dbc_msg.signals]))
    for line, (name, data, raw, phys) in zip(h.run(commands), expected):
        raw_c, phys_c, in_range = (part.split() for part in line.split("|"))
        where = f"{name} {data.hex()}"
        assert [int(v) for v in raw_c] == raw, where
        assert [float(v) for v in phys_c] == phys, where  # bit for bit: both compute raw * scale
        assert in_range == ["1"] * len(raw), where
        assert int(raw_c[0]) == e2e_crc(CODEC.data_id(name), data, 0), where  # and the CRC is right
    return len(commands)


def _check_c_to_python(h: Harness, rng: random.Random, samples: int) -> int:
    commands, expected = [], []
    for name, (packs, _) in h.directions.items():
        if not packs:
            continue
        payload = CODEC.signal_names(name)
        for i in range(samples):
            values = _random_signals(rng, name, on_grid=i % 2 == 0)
            counter = rng.randrange(15)
            msg = CODEC.encode(name, values, counter=counter)
            commands.append(f"P 0x{msg.arbitration_id:X} {counter} " + " ".join(repr(values[s]) for s in payload))
            expected.append((name, values, bytes(msg.data)))
    for line, (name, values, data) in zip(h.run(commands), expected):
        assert line == data.hex().upper(), f"{name} {values}: C {line}, Python {data.hex().upper()}"
        decoded = CODEC.decode(can.Message(arbitration_id=CODEC.frame_id(name), is_extended_id=False, dlc=8,
                                           data=bytes.fromhex(line)))
        assert decoded.name == name and decoded.crc_ok
    return len(commands)


def test_ecu_build_agrees_with_the_python_codec(ecu_build):
    """`make ecu-c`'s build: the C side unpacks what the ECU receives, packs what it sends."""
    assert ecu_build.directions == {"DriveCommand": (False, True), "VehicleState": (False, True),
                                    "ActuatorCommand": (True, False), "EcuStatus": (True, False),
                                    "EcuControl": (False, True),
                                    "RouteRequest": (False, False), "RouteStatus": (False, False)}
    rng = random.Random(7)
    assert _check_python_to_c(ecu_build, rng, SAMPLES) == 3 * SAMPLES
    assert _check_c_to_python(ecu_build, rng, SAMPLES) == 2 * SAMPLES


def test_every_message_both_ways_agrees_with_the_python_codec(all_build):
    rng = random.Random(11)
    assert _check_python_to_c(all_build, rng, SAMPLES) == len(CODEC.db.messages) * SAMPLES
    assert _check_c_to_python(all_build, rng, SAMPLES) == len(CODEC.db.messages) * SAMPLES


def test_c_encoder_rounds_like_the_python_codec(ecu_build):
    """Values between two raw steps (cantools' default C truncates; we generate with --use-round)."""
    counter = 3
    values = {"EcuMode": 1, "CycleEcho": 7, "WheelSpeedTarget": 1.2, "SteeringServoTarget": -0.12349}
    line = ecu_build.run([f"P 0x120 {counter} 1 7 1.2 -0.12349"])[0]
    assert line == bytes(CODEC.encode("ActuatorCommand", values, counter).data).hex().upper()
    assert CODEC.db.get_message_by_name("ActuatorCommand").decode(bytes.fromhex(line))["WheelSpeedTarget"] == 1.2


def test_crc_in_c_equals_crc_in_python(ecu_build):
    rng = random.Random(3)
    commands, expected = ["J " + b"123456789".hex()], [0x4B]
    for _ in range(3000):
        data_id = rng.choice([rng.randrange(0x10000), *(CODEC.data_id(n) for n in CODEC.message_names())])
        payload = bytes(rng.randrange(256) for _ in range(rng.choice([8, 8, 8, rng.randint(1, 8)])))
        commands.append(f"C 0x{data_id:04X} {payload.hex()}")
        expected.append(e2e_crc(data_id, payload, 0))
    for _ in range(200):
        payload = bytes(rng.randrange(256) for _ in range(rng.randint(0, 20)))
        commands.append(f"J {payload.hex()}" if payload else "J 00")
        expected.append(crc8_sae_j1850(payload or b"\x00"))
    assert [int(v, 16) for v in ecu_build.run(commands)] == expected


def _autosar_check(data_id: int, frame: bytes) -> bool:
    return e2e.p11.e2e_p11_check(bytearray(frame), data_id, data_id_mode=e2e.p11.E2E_P11_DATAID_BOTH)


def test_e2e_helpers_in_c_agree_with_autosar_e2e_and_python(ecu_build):
    """3,000 random frames and data IDs (the DBC's among them): e2e_protect writes the counter and
    CRC exactly where and as autosar-e2e's e2e_p11_protect does, the CRC is e2e_crc's, and
    autosar-e2e's check accepts the frame; counters 15 and short frames are refused."""
    rng = random.Random(13)
    commands, expected = [], []
    for _ in range(3000):
        data_id = rng.choice([rng.randrange(0x10000), *(CODEC.data_id(n) for n in CODEC.message_names())])
        frame, counter = bytes(rng.randrange(256) for _ in range(8)), rng.randrange(15)
        theirs = bytearray(frame)
        theirs[1] = theirs[1] & 0xF0 | counter
        e2e.p11.e2e_p11_protect(theirs, data_id, data_id_mode=e2e.p11.E2E_P11_DATAID_BOTH, increment_counter=False)
        assert theirs[0] == e2e_crc(data_id, bytes(theirs), 0) and _autosar_check(data_id, bytes(theirs))
        commands.append(f"R 0x{data_id:04X} {counter} {frame.hex()}")
        expected.append(bytes(theirs).hex().upper())
    commands += ["R 0x5B01 15 " + bytes(8).hex(), "R 0x5B01 0 " + bytes(7).hex()]
    expected += ["ERR protect", "ERR protect"]
    assert ecu_build.run(commands) == expected


def _drive_frame(counter: int, rng: random.Random) -> bytes:
    return bytes(CODEC.encode("DriveCommand", _random_signals(rng, "DriveCommand", True), counter).data)


def test_e2e_check_in_c_equals_the_python_checker(ecu_build):
    """Random frame sequences (in order, repeated, jumps, back, corrupted, counter 15, short)
    through e2e_check, and random counter/crc_ok pairs through e2e_check_counter, for random
    max deltas: the same status, one by one, as can_dbc.e2e.E2EChecker (both from
    E2E_P11CheckInit's counter 14), and ERROR where autosar-e2e's check fails."""
    rng = random.Random(5)
    data_id = CODEC.data_id("DriveCommand")
    commands, expected = [], []
    for _ in range(40):
        max_delta = rng.choice([1, 1, 2, 3, 14])
        py = E2EChecker(max_delta)
        commands.append(f"K {max_delta}")
        expected.append("OK")
        counter = rng.randrange(15)
        for _ in range(60):
            counter = (counter + rng.choice([1, 1, 1, 0, 2, 3, 7, 14])) % 15
            frame = bytearray(_drive_frame(counter, rng))
            kind = rng.random()
            if kind < 0.1:
                frame[rng.randrange(8)] ^= 1 << rng.randrange(8)  # corrupted: bad CRC (or a lucky bit 15..)
            elif kind < 0.15:
                frame[1] |= 0x0F  # counter 15 with a good CRC
                frame[0] = e2e_crc(data_id, bytes(frame), 0)
            elif kind < 0.18:
                frame = frame[:rng.randint(1, 7)]  # short: ERROR, state unchanged
            frame = bytes(frame)
            ok = len(frame) == 8 and frame[0] == e2e_crc(data_id, frame, 0)
            status = py.check(frame[1] & 0x0F if len(frame) > 1 else 0, ok)
            if len(frame) == 8:  # ERROR exactly where autosar-e2e's check fails (bad CRC or counter 15)
                assert (status is E2EStatus.ERROR) == (not _autosar_check(data_id, frame)), frame.hex()
            expected.append(str(int(status)))
            commands.append(f"E 0x{data_id:04X} {frame.hex()}")
        for _ in range(40):
            c, ok = rng.randrange(16), rng.random() < 0.9
            commands.append(f"N {c} {int(ok)}")
            expected.append(str(int(py.check(c, ok))))
    assert ecu_build.run(commands) == expected


def test_generation_is_reproducible_and_says_what_it_wrote(tmp_path, ecu_build, capsys):
    assert generate_c.main(["--out", str(tmp_path / "a")]) == 0
    printed = capsys.readouterr().out
    assert "selector_bench.h" in printed and "e2e.c" in printed
    a = {p.name: p.read_bytes() for p in (tmp_path / "a").iterdir()}
    b = {p.name: p.read_bytes() for p in ecu_build.exe.parent.iterdir() if p.name in a}
    assert sorted(a) == sorted(["selector_bench.h", "selector_bench.c", "selector_bench_e2e_ids.h", "e2e.h", "e2e.c"])
    assert a == b  # no generation date in the files
    ids = a["selector_bench_e2e_ids.h"].decode()
    for name in CODEC.message_names():
        assert f"0x{CODEC.data_id(name):04X}u" in ids


def test_bad_input_exits_2(tmp_path, capsys):
    bad = tmp_path / "bad.dbc"
    bad.write_text('VERSION ""\nBO_ 256 X: 8 N\n SG_ A : 0|8@1+ (1,0) [0|255] "" N\n')
    assert generate_c.main(["--out", str(tmp_path / "o"), "--dbc", str(bad)]) == 2
    assert generate_c.main(["--out", str(tmp_path / "o"), "--node", "NOBODY"]) == 2
    err = capsys.readouterr().err
    assert "bad.dbc" in err and "NOBODY" in err


def test_an_out_that_cannot_be_written_is_one_line_naming_it(tmp_path, capsys):
    # it was Python's repr of the OSError: "generate_c: [Errno 17] File exists: '.../afile'"
    afile = tmp_path / "afile"
    afile.touch()
    assert generate_c.main(["--out", str(afile)]) == 2
    assert capsys.readouterr().err.splitlines() == [f"generate_c: --out: cannot write to {afile}: File exists"]


@pytest.mark.parametrize("name", ["9x", "a b;", "", "x-y"])
def test_a_database_name_that_is_not_a_c_identifier_is_refused(tmp_path, capsys, name):
    # 9x wrote C that does not compile (macro names must be identifiers), "a b;" wrote `a b;.h`
    assert generate_c.main(["--out", str(tmp_path / "o"), "--database-name", name]) == 2
    assert capsys.readouterr().err.splitlines() == [
        f"generate_c: --database-name {name!r} is not a C identifier (letters, digits and _, not starting with a digit)"]
    assert not (tmp_path / "o").exists()

def test_an_e2e_header_the_c_helpers_do_not_take_is_refused(tmp_path):
    """The DBC says where CRC and counter sit; e2e.c takes them in bytes 0 and 1 only: a DBC with
    the header elsewhere (which the Python codec takes) stops `make ecu-c` with one line, exit 2."""
    from can_dbc.codec import DEFAULT_DBC_PATH

    text = DEFAULT_DBC_PATH.read_text()
    for old, new in ((" SG_ EcuControl_CRC : 0|8@1+", " SG_ EcuControl_CRC : 16|8@1+"),
                     (" SG_ EcuControl_Counter : 8|4@1+", " SG_ EcuControl_Counter : 24|4@1+")):
        assert old in text
        text = text.replace(old, new)
    moved = tmp_path / "moved.dbc"
    moved.write_text(text)
    assert Codec(moved).e2e_header_byte("EcuControl") == 2
    line = text[:text.index(" SG_ EcuControl_CRC :")].count("\n") + 1
    done = subprocess.run([sys.executable, "-m", "can_dbc.generate_c", "--out", str(tmp_path / "o"), "--dbc",
                           str(moved)], capture_output=True, text=True, cwd=Path(__file__).resolve().parents[2])
    assert done.returncode == 2 and "Traceback" not in done.stderr
    assert len(done.stderr.splitlines()) == 1 and f"moved.dbc:{line}:" in done.stderr
    assert "EcuControl: E2E header at byte 2" in done.stderr


def test_every_reject_reason_has_its_c_constant(ecu_build):
    """The ECU's C code counts under the same reasons as bench/ecu/logic.py (ID_CONFLICT included): the
    generated header names every value of the DBC's RejectReason table, and EcuStatus packs the
    highest one."""
    header = (ecu_build.exe.parent / f"{DB}.h").read_text()
    for reason in RejectReason:
        assert f"#define {DB.upper()}_ECU_STATUS_REJECT_REASON_{reason.name}_CHOICE ({int(reason)}u)" in header
    frame = ecu_build.run([f"P 0x{CODEC.frame_id('EcuStatus'):X} 4 1 0 {int(max(RejectReason))} 9"])[0]
    assert CODEC.decode(can.Message(arbitration_id=CODEC.frame_id("EcuStatus"), is_extended_id=False, dlc=8,
                                    data=bytes.fromhex(frame))).signals["RejectReason"] == max(RejectReason)


def test_the_readme_sketch_compiles_against_the_ecu_build(ecu_build):
    readme = (Path(__file__).resolve().parents[2] / "can_dbc" / "README.md").read_text()
    blocks = re.findall(r"```c\n(.*?)```", readme, flags=re.DOTALL)
    assert len(blocks) == 1
    out = ecu_build.exe.parent
    (out / "sketch.c").write_text(blocks[0])
    done = subprocess.run([CC, "-std=c99", "-Wall", "-Wextra", "-Werror", "-pedantic", "-c", "sketch.c",
                           "-o", "sketch.o"], capture_output=True, text=True, cwd=out)
    assert done.returncode == 0, done.stderr
