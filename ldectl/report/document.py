"""A small document model written as Markdown and as HTML with the same content.

A :class:`Document` is a list of blocks: headings, paragraphs, bullet lists,
tables and images (PNG files beside the document, referenced by relative
path). :meth:`Document.markdown` and :meth:`Document.html` render the same
blocks, so the two files never disagree. The HTML page is self-contained
apart from the PNGs next to it (no scripts, no external styles).
"""

from __future__ import annotations

import html
from collections.abc import Sequence
from dataclasses import dataclass, field

_STYLE = """
body { font-family: system-ui, sans-serif; max-width: 70rem; margin: 2rem auto; padding: 0 1rem; color: #222; }
table { border-collapse: collapse; margin: 0.8rem 0 1.4rem; font-size: 0.9rem; }
th, td { border: 1px solid #ccc; padding: 0.25rem 0.6rem; text-align: right; }
th:first-child, td:first-child { text-align: left; }
th { background: #f3f3f3; }
img { max-width: 100%; margin: 0.5rem 0 1.2rem; }
code { background: #f3f3f3; padding: 0 0.2rem; }
""".strip()


@dataclass
class Block:
    kind: str  # heading, paragraph, bullets, table, image
    text: str = ""
    level: int = 2
    items: list[str] = field(default_factory=list)
    header: list[str] = field(default_factory=list)
    rows: list[list[str]] = field(default_factory=list)


@dataclass
class Document:
    """Blocks in reading order; ``title`` heads both renderings."""

    title: str
    blocks: list[Block] = field(default_factory=list)

    def heading(self, text: str, level: int = 2) -> None:
        self.blocks.append(Block("heading", text, level=level))

    def paragraph(self, text: str) -> None:
        self.blocks.append(Block("paragraph", text))

    def bullets(self, items: Sequence[str]) -> None:
        self.blocks.append(Block("bullets", items=list(items)))

    def table(self, header: Sequence[str], rows: Sequence[Sequence[str]]) -> None:
        self.blocks.append(Block("table", header=list(header), rows=[list(r) for r in rows]))

    def image(self, path: str, caption: str) -> None:
        self.blocks.append(Block("image", caption, items=[path]))

    def markdown(self) -> str:
        out = [f"# {self.title}", ""]
        for block in self.blocks:
            if block.kind == "heading":
                out += ["#" * block.level + " " + block.text, ""]
            elif block.kind == "paragraph":
                out += [block.text, ""]
            elif block.kind == "bullets":
                out += [f"- {item}" for item in block.items] + [""]
            elif block.kind == "table":
                out.append("| " + " | ".join(_cell(h) for h in block.header) + " |")
                out.append("|" + "|".join(["---"] + ["---:"] * (len(block.header) - 1)) + "|")
                out += ["| " + " | ".join(_cell(c) for c in row) + " |" for row in block.rows]
                out.append("")
            elif block.kind == "image":
                out += [f"![{block.text}]({block.items[0]})", "", f"*{block.text}*", ""]
        return "\n".join(out).rstrip() + "\n"

    def html(self) -> str:
        body = [f"<h1>{_esc(self.title)}</h1>"]
        for block in self.blocks:
            if block.kind == "heading":
                body.append(f"<h{block.level}>{_esc(block.text)}</h{block.level}>")
            elif block.kind == "paragraph":
                body.append(f"<p>{_inline(block.text)}</p>")
            elif block.kind == "bullets":
                body.append("<ul>" + "".join(f"<li>{_inline(i)}</li>" for i in block.items) + "</ul>")
            elif block.kind == "table":
                head = "".join(f"<th>{_inline(h)}</th>" for h in block.header)
                rows = "".join("<tr>" + "".join(f"<td>{_inline(c)}</td>" for c in row) + "</tr>" for row in block.rows)
                body.append(f"<table><thead><tr>{head}</tr></thead><tbody>{rows}</tbody></table>")
            elif block.kind == "image":
                body.append(f'<figure><img src="{_esc(block.items[0])}" alt="{_esc(block.text)}">'
                            f"<figcaption>{_inline(block.text)}</figcaption></figure>")
        return ("<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\">"
                f"<title>{_esc(self.title)}</title><style>{_STYLE}</style></head>\n<body>\n" + "\n".join(body)
                + "\n</body></html>\n")


def _cell(text: str) -> str:
    return str(text).replace("|", "\\|").replace("\n", " ")


def _esc(text: str) -> str:
    return html.escape(str(text), quote=True)


def _inline(text: str) -> str:
    """Escape, then turn Markdown's `code` spans into <code>."""
    parts = _esc(text).split("`")
    return "".join(f"<code>{p}</code>" if i % 2 else p for i, p in enumerate(parts))
