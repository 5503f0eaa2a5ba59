"""Quote bench/results/*.md in the documentation's benchmarks page
(docs/benchmarks.md) between the bench markers: each result's opening (its
run line and first section), with a link to the whole. bench/run_all.py runs
it after the benches; the README quotes only the headline figures, by hand.

The site shows bench/results/NAME.md as bench/NAME.md (docs/hooks/palro_docs.py),
so the links here are to that page."""

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
PAGE = ROOT / "docs" / "benchmarks.md"
BEGIN, END = "<!-- bench:begin -->", "<!-- bench:end -->"
ORDER = [("robot", "Robot on the bus"), ("rnnpb", "RNNPB"), ("generator", "Generator stream"),
         ("act", "Playing on the robot"), ("coordinator", "Q-learning coordinator"), ("voice", "Voice listener"),
         ("scale", "Scale"), ("fidelity", "Fidelity off the suite"), ("viewer", "Live view"), ("soak", "Soak"), ("load", "Many clients"),
         ("realtime", "Robot timing under load"), ("dxl_bus", "Dynamixel bus cycle"),
         ("dxl_latency", "Dynamixel target latency")]


def opening(md: Path) -> str:
    """The result without its title, up to its second section; headings
    demoted below the page's section for this result."""
    lines, sections = [], 0
    for line in md.read_text().strip().splitlines()[1:]:
        if line.startswith("## "):
            sections += 1
            if sections == 2:
                lines.append(f"(… [the rest](bench/{md.stem}.md))")
                break
        # A result's pictures sit beside it, which the site shows under bench/.
        line = re.sub(r"\]\(([^/():]+\.png)\)", r"](bench/\1)", line)
        lines.append("#" + line if line.startswith("#") else line)
    return "\n".join(lines).strip()


def section() -> str:
    parts = []
    for name, title in ORDER:
        md = ROOT / "bench" / "results" / f"{name}.md"
        if md.exists():
            parts.append(f"## {title} ([bench/results/{name}.md](bench/{name}.md))\n\n{opening(md)}\n")
    return "\n".join(parts)


def update(page: Path = PAGE) -> None:
    text = page.read_text()
    block = f"{BEGIN}\n{section()}{END}"
    if BEGIN in text:
        head, rest = text.split(BEGIN, 1)
        text = head + block + rest.split(END, 1)[1]
    else:
        text = text.rstrip() + "\n\n" + block + "\n"
    page.write_text(text)


if __name__ == "__main__":
    update()
