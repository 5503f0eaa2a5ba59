"""Quote bench/results/*.md in README.md between the bench markers: each
result's opening (its run line and first section), with a link to the whole."""

from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
BEGIN, END = "<!-- bench:begin -->", "<!-- bench:end -->"
ORDER = [("robot", "Robot on the bus"), ("rnnpb", "RNNPB"), ("generator", "Generator stream"),
         ("act", "Playing on the robot"), ("coordinator", "Q-learning coordinator"), ("voice", "Voice listener"),
         ("scale", "Scale"), ("viewer", "Live view"), ("soak", "Soak"), ("load", "Many clients")]


def opening(md: Path) -> str:
    """The result without its title, up to its second section; headings
    demoted below the README's."""
    lines, sections = [], 0
    for line in md.read_text().strip().splitlines()[1:]:
        if line.startswith("## "):
            sections += 1
            if sections == 2:
                lines.append(f"(… the rest in {md.relative_to(ROOT)})")
                break
        lines.append("###" + line if line.startswith("#") else line)
    return "\n".join(lines).strip()


def section() -> str:
    parts = []
    for name, title in ORDER:
        md = ROOT / "bench" / "results" / f"{name}.md"
        if md.exists():
            parts.append(f"### {title} ([bench/results/{name}.md](bench/results/{name}.md))\n\n{opening(md)}\n")
    return "\n".join(parts)


if __name__ == "__main__":
    readme = ROOT / "README.md"
    text = readme.read_text()
    block = f"{BEGIN}\n{section()}{END}"
    if BEGIN in text:
        head, rest = text.split(BEGIN, 1)
        text = head + block + rest.split(END, 1)[1]
    else:
        text = text.rstrip() + "\n\n" + block + "\n"
    readme.write_text(text)
