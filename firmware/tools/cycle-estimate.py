#!/usr/bin/env python3
"""Cortex-M0+ cycle estimate of the emulated test vector, from a QEMU execution trace.

QEMU counts instructions, not cycles. This script weighs the executed instructions with the
Cortex-M0+ timings (ARM DDI 0484C, table 3-1; single-cycle multiplier as on the RP2040;
zero-wait-state memory, i.e. XIP cache hits) to get cycles per instruction:

    cd firmware/qemu-check && cargo build --release --target thumbv6m-none-eabi
    timeout 4 qemu-system-arm -machine microbit -nographic -monitor none \
        -semihosting-config enable=on,target=native -icount shift=6 \
        -d in_asm,exec,nochain -D /tmp/trace.log \
        -kernel target/thumbv6m-none-eabi/release/echolock-qemu-check >/dev/null
    python3 ../tools/cycle-estimate.py /tmp/trace.log

The first fifth of the trace (start-up, settings validation) is left out.
"""
import re
import sys

LOAD_STORE = {"ldr", "ldrb", "ldrh", "ldrsb", "ldrsh", "str", "strb", "strh"}


def registers(operands):
    m = re.search(r"\{(.*)\}", operands)
    if not m:
        return 1
    n = 0
    for part in m.group(1).split(","):
        part = part.strip()
        if "-" in part:
            a, b = part.split("-")
            n += int(b[1:]) - int(a[1:]) + 1
        else:
            n += 1
    return n


def main(path):
    blocks, trace, current = {}, [], None
    with open(path) as f:
        for line in f:
            if line.startswith("IN:"):
                current = []
                continue
            m = re.match(r"0x([0-9a-f]+):\s+((?:[0-9a-f]{4} )+)\s*(\S+)\s*(.*)", line)
            if m and current is not None:
                size = len(m.group(2).split()) * 2
                current.append((int(m.group(1), 16), m.group(3), m.group(4), size))
                continue
            if line.startswith("Trace"):
                pc = int(line.split("[")[1].split("/")[1], 16)
                if current:
                    blocks.setdefault(pc, current)
                    current = None
                trace.append(pc)
    cycles = instructions = 0
    classes = {}
    for i in range(len(trace) // 5, len(trace) - 1):
        block = blocks.get(trace[i])
        if not block:
            continue
        for j, (addr, mnemonic, operands, size) in enumerate(block):
            m = mnemonic.split(".")[0]
            if m in LOAD_STORE:
                c, k = 2, "load/store"
            elif m in ("ldm", "stm", "push"):
                c, k = 1 + registers(operands), "ldm/stm/push/pop"
            elif m == "pop":
                c, k = (3 if "pc" in operands else 1) + registers(operands), "ldm/stm/push/pop"
            elif m == "bl":
                c, k = 3, "branch"
            elif m in ("bx", "blx", "b"):
                c, k = 2, "branch"
            elif m.startswith("b") and len(m) == 3 and m not in ("bic",):
                taken = j == len(block) - 1 and trace[i + 1] != addr + size
                c, k = (2 if taken else 1), "branch"
            elif m in ("muls", "mul"):
                c, k = 1, "multiply"
            else:
                c, k = 1, "alu"
            cycles += c
            instructions += 1
            classes[k] = classes.get(k, 0) + 1
    print(f"instructions {instructions}, cycles {cycles}, CPI {cycles / instructions:.3f}")
    for k, v in sorted(classes.items(), key=lambda x: -x[1]):
        print(f"  {k:18} {100 * v / instructions:5.1f} %")


if __name__ == "__main__":
    main(sys.argv[1] if len(sys.argv) > 1 else "/tmp/trace.log")
