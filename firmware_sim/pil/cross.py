"""Cross-compile a generated solver for a Cortex-M target board and report what it costs there.

``make cross TARGET=cortex-m4f`` runs ``python -m firmware_sim.pil.cross``: generate the solver
for the target (its float type), build ``libmpc.a`` and the PIL firmware with ``firmware.mk``
(arm-none-eabi-gcc, the generated mpc.mk's -std=c99 -Wall -Wextra -pedantic, plus -Werror), then

- flash = .text + .rodata (+ .data initial values), RAM = .data + .bss, of the solver library;
- stack = the deepest chain from a public entry point of the solver (and, separately, of the
  controller mpc_step with [estimator]) over the call graph of
  -fcallgraph-info=su (per-function frames of -fstack-usage); library calls gcc emits
  (memcpy, memmove, memset; libgcc) are sized from their code in the linked firmware;
- ``arm-none-eabi-nm -u``: the library may need only memcpy, memmove and memset (gcc's
  freestanding contract: it emits them for copy and fill loops), no heap, no other libc, no
  soft-float helpers;

and fail when flash, RAM or stack exceed the bounds (default 128 KB, 32 KB, 1 KB).
"""
from __future__ import annotations

import argparse
import re
import shutil
import subprocess
import sys
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path

from firmware_sim.pil import PilError
from firmware_sim.pil.protocol import Layout

TOOLCHAIN_PACKAGES = "gcc-arm-none-eabi libnewlib-arm-none-eabi"
ALLOWED_UNDEFINED = ("memcpy", "memmove", "memset")
PUBLIC_ENTRIES = ("solve", "solve_trace", "reset", "input_sequence")
STEP_ENTRIES = ("step", "step_trace", "estimator_reset", "disturbance", "last_qp")   # with [estimator]
PREFIX = "mpc"                       # the firmware calls mpc_solve: PIL builds use this prefix


@dataclass(frozen=True)
class Bounds:
    """Fail the build above these (bytes)."""
    flash_bytes: int = 128 * 1024
    ram_bytes: int = 32 * 1024
    stack_bytes: int = 1024


def pil_dir() -> Path:
    return Path(str(resources.files("firmware_sim") / "pil"))


def _tool(name: str) -> str:
    return f"arm-none-eabi-{name}"


def check_toolchain() -> None:
    """One line naming the Debian packages when the cross toolchain is missing."""
    cc = _tool("gcc")
    if shutil.which(cc) is None:
        raise PilError(f"{cc} not found: install the Debian packages {TOOLCHAIN_PACKAGES}")
    if shutil.which("make") is None:
        raise PilError("make not found: install the Debian package make")
    libc = subprocess.run([cc, "-mcpu=cortex-m4", "-mthumb", "-print-file-name=libc_nano.a"],
                          capture_output=True, text=True).stdout.strip()
    if not Path(libc).is_absolute():
        raise PilError(f"newlib for {cc} not found: install the Debian packages {TOOLCHAIN_PACKAGES}")


@dataclass(frozen=True)
class FirmwareBuild:
    """A cross-compiled solver: static library, PIL firmware and where they came from."""
    target: str
    machine: str               # QEMU machine, e.g. mps2-an386
    solver_dir: Path
    build_dir: Path
    library: Path
    elf: Path
    layout: Layout


def target_machine(target) -> str:
    if not target.qemu_machine:
        raise PilError(f"--target {target.name}: not a Cortex-M target board (no QEMU machine in targets.toml)")
    script = pil_dir() / f"{target.qemu_machine}.ld"
    if not script.exists():
        raise PilError(f"--target {target.name}: no linker script {script.name} for QEMU machine {target.qemu_machine}")
    return target.qemu_machine


def _first_error(text: str) -> str:
    for line in text.splitlines():
        if "error" in line.lower() or "undefined reference" in line:
            return line.strip()
    lines = [ln for ln in text.splitlines() if ln.strip()]
    return lines[-1].strip() if lines else "no output"


def retargeted_cflags(solver_dir: Path, generated_for, target) -> str:
    """The folder's MPC_CFLAGS (its mpc.mk: C standard and warnings, then its target's flags) with
    the flags of ``generated_for`` replaced by those of ``target``: the same C built for another
    board, e.g. a host folder cross-compiled for a Cortex-M of the same float type."""
    mk = solver_dir / f"{PREFIX}.mk"
    line = next((ln for ln in mk.read_text().splitlines() if ln.startswith(f"{PREFIX.upper()}_CFLAGS :=")), "")
    flags, tail = line.partition(":=")[2].strip(), " ".join(generated_for.cflags)
    if not line or not flags.endswith(tail):
        raise PilError(f"{mk}: no {PREFIX.upper()}_CFLAGS ending in the flags of target {generated_for.name} "
                       f"({tail}); cannot build it for {target.name}")
    return f"{flags[:len(flags) - len(tail)].strip()} {' '.join(target.cflags)}".strip()


def build_firmware(solver_dir: str | Path, build_dir: str | Path, echo: bool = False,
                   target_name: str | None = None) -> FirmwareBuild:
    """Build libmpc.a and pil_firmware.elf from a generated folder with firmware.mk, for the target
    it was generated for, or for ``target_name`` (the folder's C with that board's compiler and
    flags; the caller checks the float type suits the board's FPU)."""
    import json  # noqa: PLC0415
    from codegen.targets import get_target  # noqa: PLC0415

    check_toolchain()
    solver_dir, build_dir = Path(solver_dir).resolve(), Path(build_dir).resolve()
    for folder in (solver_dir, build_dir, pil_dir()):
        if re.search(r"\s", str(folder)):
            raise PilError(f"{folder}: make cannot build in a path with spaces; choose another folder")
    context_file = solver_dir / f"{PREFIX}_context.json"
    if not context_file.exists():
        raise PilError(f"{solver_dir}: no {PREFIX}_context.json (generate the solver with prefix {PREFIX})")
    ctx = json.loads(context_file.read_text())
    target = get_target(target_name or ctx["target"])
    machine = target_machine(target)
    cmd = ["make", "--no-print-directory", "-f", str(pil_dir() / "firmware.mk"), f"SOLVER={solver_dir}",
           f"BUILD={build_dir}", f"LDSCRIPT={machine}.ld"]
    if target.name != ctx["target"]:
        cmd += [f"MPC_CC={target.cc}", f"MPC_CFLAGS={retargeted_cflags(solver_dir, get_target(ctx['target']), target)}"]
    proc = subprocess.run(cmd, capture_output=True, text=True)
    if echo:
        sys.stdout.write(proc.stdout)
        sys.stdout.flush()
    if proc.returncode != 0:
        raise PilError(f"cross-compiling for {target.name} failed: {_first_error(proc.stderr + proc.stdout)}")
    layout = Layout(nx=ctx["nx"], nu=ctx["nu"], horizon=ctx["horizon"], double=ctx["float"] == "double",
                    nd=int(ctx["estimator"]["nd"]) if ctx.get("estimator") else 0)
    return FirmwareBuild(target=target.name, machine=machine, solver_dir=solver_dir, build_dir=build_dir,
                         library=build_dir / f"lib{PREFIX}.a", elf=build_dir / "pil_firmware.elf", layout=layout)


# ---------------------------------------------------------------------------- sizes

def _run(args: list[str]) -> str:
    proc = subprocess.run(args, capture_output=True, text=True)
    if proc.returncode != 0:
        raise PilError(f"{args[0]} failed: {_first_error(proc.stderr)}")
    return proc.stdout


_IGNORED_SECTIONS = re.compile(r"^(\.comment|\.ARM\.attributes|\.debug.*|\.note.*|\.group|Total)$")


def section_sizes(library: Path) -> dict[str, int]:
    """Bytes of .text, .rodata, .data, .bss (and any other allocated section) over the library."""
    sizes = {"text": 0, "rodata": 0, "data": 0, "bss": 0, "other": 0}
    for line in _run([_tool("size"), "-A", str(library)]).splitlines():
        parts = line.split()
        if len(parts) != 3 or not parts[1].isdigit() or _IGNORED_SECTIONS.match(parts[0]):
            continue
        name, size = parts[0], int(parts[1])
        kind = next((k for k in ("text", "rodata", "data", "bss") if name == f".{k}" or name.startswith(f".{k}.")),
                    "other")
        sizes[kind] += size
    return sizes


def undefined_symbols(library: Path) -> tuple[list[str], list[str]]:
    """(symbols the library needs from outside, of which those not allowed)."""
    undefined, defined = set(), set()
    for line in _run([_tool("nm"), "-u", str(library)]).splitlines():
        parts = line.split()
        if len(parts) == 2 and parts[0] == "U":
            undefined.add(parts[1])
    for line in _run([_tool("nm"), "--defined-only", str(library)]).splitlines():
        parts = line.split()
        if len(parts) == 3:
            defined.add(parts[2])
    external = sorted(undefined - defined)
    return external, [s for s in external if s not in ALLOWED_UNDEFINED]


# ---------------------------------------------------------------------------- stack

_NODE = re.compile(r'node: \{ title: "([^"]+)" label: "([^"]*)"')
_EDGE = re.compile(r'edge: \{ sourcename: "([^"]+)" targetname: "([^"]+)"')
_FRAME = re.compile(r"\\n(\d+) bytes \(([a-z,]+)\)")


@dataclass
class CallGraph:
    frames: dict[str, int] = field(default_factory=dict)       # node -> frame bytes
    names: dict[str, str] = field(default_factory=dict)        # node -> function name
    calls: dict[str, set[str]] = field(default_factory=dict)   # node -> callee nodes
    external: set[str] = field(default_factory=set)            # nodes without a frame


def read_call_graph(ci_files: list[Path]) -> CallGraph:
    """Merge gcc's -fcallgraph-info=su files (VCG) of the library's objects."""
    g = CallGraph()
    for path in ci_files:
        text = path.read_text()
        for title, label in _NODE.findall(text):
            g.names.setdefault(title, label.split("\\n")[0].replace("__builtin_", ""))
            m = _FRAME.search(label)
            if m:
                if m.group(2) not in ("static", "dynamic,bounded"):
                    raise PilError(f"{g.names[title]}: stack frame of unbounded size ({m.group(2)})")
                g.frames[title] = int(m.group(1))
            g.calls.setdefault(title, set())
        for src, dst in _EDGE.findall(text):
            g.calls.setdefault(src, set()).add(dst)
            g.calls.setdefault(dst, set())
    g.external = {n for n in g.calls if n not in g.frames}
    return g


_PUSH = re.compile(r"\s(?:push(?:\.w)?|stmdb(?:\.w)?\s+sp!,)\s*\{([^}]*)\}")
_VPUSH = re.compile(r"\svpush\s*\{([^}]*)\}")
_SUB_SP = re.compile(r"\ssub(?:\.w|w)?\s+sp,\s*(?:sp,\s*)?#(\d+)")
_STR_PRE = re.compile(r"\sstr(?:\.w)?\s+\w+,\s*\[sp,\s*#-(\d+)\]!")
_DIRECT = re.compile(r"\s(?:bl|blx|b(?:eq|ne|cs|cc|hs|lo|mi|pl|vs|vc|hi|ls|ge|lt|gt|le)?(?:\.w|\.n)?)"
                     r"\s+[0-9a-f]+ <([^>+]+)(?:\+0x[0-9a-f]+)?>")
_INDIRECT = re.compile(r"\sblx\s+(?:r\d+|ip|lr)\b")


def _register_count(regs: str) -> int:
    n = 0
    for part in regs.split(","):
        part = part.strip()
        if "-" in part:
            a, b = (int(re.sub(r"\D", "", x)) for x in part.split("-"))
            n += b - a + 1
        elif part:
            n += 1
    return n


_RETURN = re.compile(r"\s(?:bx\s+lr|pop(?:\.w)?\s*\{[^}]*pc\}|ldm(?:ia)?(?:\.w)?\s+sp!,\s*\{[^}]*pc\}|b(?:\.w|\.n)?\s+[0-9a-f]+ <|ldr(?:\.w)?\s+pc,)")


def code_call_graph(elf: Path) -> dict[str, tuple[int, set[str]]]:
    """Stack frame and callees of every function of the linked firmware, from its code: the
    frame is the sum of every push, vpush and sp decrement (an upper bound), the callees every
    bl, every branch into another function (tail calls) and the next function when the code
    runs into it.  Used for what the library calls outside itself (memcpy, memset, libgcc),
    which has no -fstack-usage record; a function is known by each of its symbols (aliases)."""
    aliases: dict[int, set[str]] = {}
    for line in _run([_tool("nm"), str(elf)]).splitlines():
        parts = line.split()
        if len(parts) == 3 and parts[1] in "Tt":
            aliases.setdefault(int(parts[0], 16) & ~1, set()).add(parts[2])
    blocks: list[tuple[int, str, int, set[str], str]] = []     # address, label, frame, callees, last
    for line in _run([_tool("objdump"), "-d", "--no-show-raw-insn", str(elf)]).splitlines():
        m = re.match(r"^([0-9a-f]+) <([^>]+)>:$", line)
        if m:
            blocks.append((int(m.group(1), 16), m.group(2), 0, set(), ""))
            continue
        if not blocks or not re.match(r"^\s+[0-9a-f]+:\s", line):
            continue
        addr, label, frame, callees, _ = blocks[-1]
        if _INDIRECT.search(line):
            callees.add("<indirect call>")
        if (c := _DIRECT.search(line)) and c.group(1) != label:
            callees.add(c.group(1))
        if (p := _PUSH.search(line)):
            frame += 4 * _register_count(p.group(1))
        elif (p := _VPUSH.search(line)):
            frame += (8 if p.group(1).strip().startswith("d") else 4) * _register_count(p.group(1))
        elif (p := _SUB_SP.search(line)) or (p := _STR_PRE.search(line)):
            frame += int(p.group(1))
        if not re.search(r"\s(?:nop(?:\.w)?$|\.word\s|\.short\s|\.byte\s)", line):   # padding, literal pools
            blocks[-1] = (addr, label, frame, callees, line)
        else:
            blocks[-1] = (addr, label, frame, callees, blocks[-1][4])
    code: dict[str, tuple[int, set[str]]] = {}
    for i, (addr, label, frame, callees, last) in enumerate(blocks):
        if i + 1 < len(blocks) and not _RETURN.search(last):
            callees.add(blocks[i + 1][1])                       # runs into the next function
        for name in aliases.get(addr, set()) | {label}:
            code[name] = (frame, callees)
    return code


def worst_stack(g: CallGraph, entry: str, code: dict[str, tuple[int, set[str]]]) -> tuple[int, list[tuple[str, int]]]:
    """(bytes, [(function, frame), ...]) of the deepest call chain from ``entry``: the
    library's own functions from gcc's call graph, anything else from the firmware's code."""
    memo: dict[str, tuple[int, list[tuple[str, int]]]] = {}
    active: set[str] = set()

    def visit(node: str) -> tuple[int, list[tuple[str, int]]]:
        if node in memo:
            return memo[node]
        name = g.names.get(node, node)
        if node in active:
            raise PilError(f"{name}: recursion in the solver's call graph; its stack is unbounded")
        if node in g.frames:
            frame, callees = g.frames[node], g.calls.get(node, set())
        elif name in code:
            frame, callees = code[name]
        elif name == "<indirect call>" or node == "__indirect_call":
            raise PilError("the solver makes an indirect call; its stack cannot be bounded")
        else:
            raise PilError(f"{name}: called by the solver but its code is not in the firmware")
        active.add(node)
        deepest: tuple[int, list[tuple[str, int]]] = (0, [])
        for callee in sorted(callees):
            below = visit(callee)
            if below[0] > deepest[0]:
                deepest = below
        active.discard(node)
        memo[node] = (frame + deepest[0], [(name, frame)] + deepest[1])
        return memo[node]

    return visit(entry)


# ---------------------------------------------------------------------------- report

@dataclass(frozen=True)
class SizeReport:
    target: str
    float_type: str
    sections: dict[str, int]
    flash_bytes: int
    ram_bytes: int
    stack_bytes: int
    stack_chain: list[tuple[str, int]]
    stack_entry: str
    undefined: list[str]
    forbidden: list[str]
    # the same for the controller's entries (mpc_step, ...; None without [estimator])
    step_stack_bytes: int | None = None
    step_stack_chain: list[tuple[str, int]] = field(default_factory=list)

    def to_json(self) -> dict:
        return {"target": self.target, "float": self.float_type, "flash_bytes": self.flash_bytes,
                "ram_bytes": self.ram_bytes, "stack_bytes": self.stack_bytes, "sections": dict(self.sections),
                "stack_chain": [{"function": f, "frame_bytes": b} for f, b in self.stack_chain],
                "step_stack_bytes": self.step_stack_bytes,
                "step_stack_chain": [{"function": f, "frame_bytes": b} for f, b in self.step_stack_chain],
                "undefined_symbols": list(self.undefined)}


def size_report(build: FirmwareBuild) -> SizeReport:
    sections = section_sizes(build.library)
    undefined, forbidden = undefined_symbols(build.library)
    graph = read_call_graph(sorted((build.build_dir / "solver").glob("*.ci")))
    code = code_call_graph(build.elf)
    def deepest(entries) -> tuple[tuple[int, list[tuple[str, int]]], str]:
        worst: tuple[int, list[tuple[str, int]]] = (-1, [])
        entry_name = ""
        for entry in entries:
            name = f"{PREFIX}_{entry}"
            if name not in graph.calls:
                raise PilError(f"{build.library.name}: no {name} in the call graph")
            depth = worst_stack(graph, name, code)
            if depth[0] > worst[0]:
                worst, entry_name = depth, name
        return worst, entry_name

    worst, entry_name = deepest(PUBLIC_ENTRIES)
    step = deepest(STEP_ENTRIES)[0] if build.layout.nd else (None, [])
    return SizeReport(
        target=build.target, float_type="double" if build.layout.double else "float", sections=sections,
        flash_bytes=sections["text"] + sections["rodata"] + sections["data"] + sections["other"],
        ram_bytes=sections["data"] + sections["bss"], stack_bytes=worst[0], stack_chain=worst[1],
        stack_entry=entry_name, undefined=undefined, forbidden=forbidden, step_stack_bytes=step[0],
        step_stack_chain=step[1])


def violations(report: SizeReport, bounds: Bounds, step: bool = False) -> list[str]:
    """What exceeds the bounds; ``step``: the stack of the controller's entries (mpc_step) too."""
    out = []
    for key, label in (("flash_bytes", "flash"), ("ram_bytes", "RAM"), ("stack_bytes", "stack")):
        have, limit = getattr(report, key), getattr(bounds, key)
        if have > limit:
            out.append(f"{label} {have} B exceeds the bound {limit} B")
    if step and report.step_stack_bytes is not None and report.step_stack_bytes > bounds.stack_bytes:
        out.append(f"stack of {PREFIX}_step {report.step_stack_bytes} B exceeds the bound {bounds.stack_bytes} B")
    if report.forbidden:
        soft = any(s.startswith(("__aeabi_d", "__aeabi_f")) for s in report.forbidden)
        out.append("the library needs " + ", ".join(report.forbidden) +
                   f" (allowed from outside: {', '.join(ALLOWED_UNDEFINED)})" +
                   ("; __aeabi_* are software floating point: the target's FPU lacks this precision" if soft else ""))
    return out


def format_report(report: SizeReport, bounds: Bounds) -> str:
    s = report.sections

    def size(b: int) -> str:
        return f"{b // 1024} KB" if b % 1024 == 0 else f"{b} B"

    def line(label: str, value: int, bound: int, detail: str) -> str:
        return f"  {label:<6}{value:>8} B  ({value / 1024:6.1f} KB, bound {size(bound)})  {detail}"

    chain = " -> ".join(f"{f} {b}" for f, b in report.stack_chain)
    other = f" + other {s['other']}" if s["other"] else ""
    return "\n".join([
        f"size report: lib{PREFIX}.a for {report.target} ({report.float_type})",
        line("flash", report.flash_bytes, bounds.flash_bytes,
             f"text {s['text']} + rodata {s['rodata']} + data {s['data']}{other}"),
        line("RAM", report.ram_bytes, bounds.ram_bytes, f"data {s['data']} + bss {s['bss']}"),
        line("stack", report.stack_bytes, bounds.stack_bytes, f"worst chain: {chain}"),
        *([line("step", report.step_stack_bytes, bounds.stack_bytes, "stack of the controller, worst chain: "
                + " -> ".join(f"{f} {b}" for f, b in report.step_stack_chain))]
          if report.step_stack_bytes is not None else []),
        "  needs  " + (", ".join(report.undefined) if report.undefined else "nothing") +
        " from outside (nm -u); no heap, no other libc",
    ])


def cross_build(config, target_name: str, out_dir: str | Path, float_type: str | None = None,
                echo: bool = False, **options) -> tuple[FirmwareBuild, SizeReport]:
    """Generate the solver for ``target_name`` into out_dir/solver (``options``: more
    GenerateOptions), cross-compile it into out_dir/build and measure it."""
    from codegen.render import GenerateOptions, generate  # noqa: PLC0415
    from codegen.targets import get_target  # noqa: PLC0415

    check_toolchain()
    target_machine(get_target(target_name))
    out_dir = Path(out_dir)
    if re.search(r"\s", str(out_dir.resolve())):
        raise PilError(f"{out_dir}: make cannot build in a path with spaces; choose another folder")
    g = generate(config, out_dir / "solver", GenerateOptions(target=target_name, float_type=float_type, prefix=PREFIX,
                                                             **options))
    build = build_firmware(g.out_dir, out_dir / "build", echo=echo)
    return build, size_report(build)


def add_bound_arguments(p: argparse.ArgumentParser) -> None:
    d = Bounds()
    p.add_argument("--max-flash", type=int, default=d.flash_bytes, metavar="BYTES",
                   help=f"fail above this much flash (default {d.flash_bytes})")
    p.add_argument("--max-ram", type=int, default=d.ram_bytes, metavar="BYTES",
                   help=f"fail above this much RAM (default {d.ram_bytes})")
    p.add_argument("--max-stack", type=int, default=d.stack_bytes, metavar="BYTES",
                   help=f"fail above this much stack (default {d.stack_bytes})")


def bounds_from_args(args: argparse.Namespace) -> Bounds:
    from codegen.robot import ConfigError  # noqa: PLC0415
    for flag in ("max_flash", "max_ram", "max_stack"):
        if getattr(args, flag) <= 0:
            raise ConfigError(f"--{flag.replace('_', '-')} {getattr(args, flag)}: must be positive")
    return Bounds(flash_bytes=args.max_flash, ram_bytes=args.max_ram, stack_bytes=args.max_stack)


def main(argv: list[str] | None = None) -> int:
    """``make cross``: generate, cross-compile, print the size report, fail above the bounds."""
    from codegen.cli import add_robot_arguments, config_from_args, write_json  # noqa: PLC0415
    from codegen.robot import ConfigError  # noqa: PLC0415

    p = argparse.ArgumentParser(prog="python -m firmware_sim.pil.cross", description=main.__doc__)
    add_robot_arguments(p)
    p.add_argument("--target", default="cortex-m4f", help="cortex-m4f | cortex-m7 (default cortex-m4f)")
    p.add_argument("--float", dest="float_type", choices=("float", "double"), help="default: the target's")
    p.add_argument("--out", required=True, metavar="DIR", help="build folder (solver/ and build/ inside)")
    p.add_argument("--json", metavar="FILE", help="also write the size report as JSON")
    add_bound_arguments(p)
    args = p.parse_args(argv)
    try:
        bounds = bounds_from_args(args)
        build, report = cross_build(config_from_args(args), args.target, args.out, args.float_type, echo=True)
        print(format_report(report, bounds))
        if args.json:
            write_json(args.json, {**report.to_json(), "bounds": vars(bounds)})
        failed = violations(report, bounds, step=True)
    except (ConfigError, PilError) as err:
        print(f"cross: error: {err}", file=sys.stderr)
        return 2
    if failed:
        for v in failed:
            print(f"cross: FAILED: {v}", file=sys.stderr)
        return 1
    print(f"cross: OK: {build.library} and {build.elf}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
