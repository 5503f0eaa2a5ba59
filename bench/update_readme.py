"""Copy bench/results/*.md into README.md between the bench markers."""

from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
BEGIN, END = "<!-- bench:begin -->", "<!-- bench:end -->"
ORDER = [("robot", "Robot on the bus"), ("rnnpb", "RNNPB"), ("generator", "Generator stream"),
         ("act", "Playing on the robot"), ("coordinator", "Q-learning coordinator"), ("voice", "Voice listener"),
         ("scale", "Scale"), ("viewer", "Live view"), ("soak", "Soak")]


def section() -> str:
    parts = []
    for name, title in ORDER:
        md = ROOT / "bench" / "results" / f"{name}.md"
        if md.exists():
            # Demote the result's own headings below this section's.
            body = "\n".join("###" + line if line.startswith("#") else line
                             for line in md.read_text().strip().splitlines())
            parts.append(f"### {title} (`bench/results/{name}.md`)\n\n{body}\n")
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
