"""Check the links of README.md and docs/**/*.md:

    python tools/doc_links.py [REPO]     # prints each broken link as FILE:LINE: ...; exits 1 if any

Every relative target of a Markdown link `[text](target)`, image `![alt](target)`, reference
definition `[label]: target`, HTML `<a href=...>` or `<img src=...>` must be a file (or folder)
relative to the Markdown file (a leading / means the repository root), its `?query` and `#anchor`
aside; an anchor into a Markdown file (`file.md#section`, `#section`) must be one of that file's
headings by GitHub's rule (slug()) or an `<a name/id=...>`; an image must be a non-empty image
file (by its magic bytes). http(s), mailto and other URLs with a scheme are not followed. Links in
fenced code blocks, inline code and HTML comments are not links. tests/core/front_doors/test_docs.py
holds README.md and docs/ to it."""
from __future__ import annotations

import re
import sys
import unicodedata
from dataclasses import dataclass
from pathlib import Path
from urllib.parse import unquote

ROOT = Path(__file__).resolve().parents[1]

FENCE = re.compile(r"^ {0,3}(`{3,}|~{3,})(.*)$")
# a code span: a run of backticks up to the same run, not across a blank line
CODE_SPAN = re.compile(r"(?<!`)(`+)(?!`)((?:[^\n]|\n(?![ \t]*\n))*?)(?<!`)\1(?!`)")
COMMENT = re.compile(r"<!--.*?-->", re.S)
# [text](target "title"): the text may hold one level of brackets ([![alt](img)](link)); the target
# may be <in angle brackets> or hold balanced parentheses
LINK = re.compile(r"(!?)\[((?:[^\[\]]|\[[^\[\]]*\])*)\]\(\s*(<[^<>\n]*>|(?:[^\s()]|\([^\s()]*\))+)"
                  r"(?:\s+(?:\"[^\"]*\"|'[^']*'|\([^)]*\)))?\s*\)")
REFERENCE = re.compile(r"^ {0,3}\[([^\]^][^\]]*)\]:\s*(<[^<>\n]*>|\S+)", re.M)
TAG = re.compile(r"<(a|img)\b([^>]*)>", re.I)
ATTRIBUTE = re.compile(r"""\b([\w-]+)\s*=\s*(?:"([^"]*)"|'([^']*)'|([^\s"'>]+))""")
ATX = re.compile(r"^ {0,3}(#{1,6})(?:[ \t]+(.*?))?(?:[ \t]+#+)?[ \t]*$")
SETEXT = re.compile(r"^ {0,3}(=+|-+)[ \t]*$")
SCHEME = re.compile(r"^(?:[a-zA-Z][a-zA-Z0-9+.-]*:|//)")
IMAGE_MAGIC = (b"\x89PNG\r\n\x1a\n", b"\xff\xd8\xff", b"GIF87a", b"GIF89a", b"BM")


@dataclass(frozen=True)
class Link:
    line: int
    target: str
    image: bool


@dataclass(frozen=True)
class Broken:
    file: Path
    line: int
    target: str
    why: str

    def __str__(self):
        return f"{self.file}:{self.line}: {self.target} ({self.why})"


def markdown_files(repo: Path) -> list[Path]:
    """README.md and every docs/**/*.md."""
    readme = [repo / "README.md"] if (repo / "README.md").is_file() else []
    return readme + sorted((repo / "docs").rglob("*.md"))


def blank(text: str, start: int, end: int) -> str:
    """text with [start, end) spaced out, its newlines kept (so offsets and line numbers stay)."""
    return text[:start] + re.sub(r"[^\n]", " ", text[start:end]) + text[end:]


def without_code_blocks(text: str) -> str:
    """text with its fenced code blocks blanked (an unclosed fence runs to the end, as CommonMark)."""
    lines, out, fence = text.split("\n"), [], None
    for line in lines:
        m = FENCE.match(line)
        if fence is None:
            if m and not (m.group(1)[0] == "`" and "`" in m.group(2)):
                fence = m.group(1)
                out.append(" " * len(line))
            else:
                out.append(line)
        else:
            if m and m.group(1)[0] == fence[0] and len(m.group(1)) >= len(fence) and not m.group(2).strip():
                fence = None
            out.append(" " * len(line))
    return "\n".join(out)


def prose(text: str) -> str:
    """The text where links can be: code blocks, code spans and HTML comments blanked."""
    text = without_code_blocks(text)
    for pattern in (COMMENT, CODE_SPAN):
        for m in reversed(list(pattern.finditer(text))):
            text = blank(text, m.start(), m.end())
    return text


def links(text: str) -> list[Link]:
    """Every link, image, reference definition and <a href>/<img src> of a Markdown text."""
    text, found = prose(text), []

    def line(offset):
        return text.count("\n", 0, offset) + 1

    def scan(start, end):
        for m in LINK.finditer(text, start, end):
            found.append(Link(line(m.start(3)), m.group(3).strip("<>"), m.group(1) == "!"))
            scan(m.start(2), m.end(2))        # an image inside a link's text

    scan(0, len(text))
    for m in REFERENCE.finditer(text):
        found.append(Link(line(m.start(2)), m.group(2).strip("<>"), False))
    for m in TAG.finditer(text):
        for a in ATTRIBUTE.finditer(m.group(2)):
            name = a.group(1).lower()
            if (m.group(1).lower(), name) in (("a", "href"), ("img", "src")):
                value = next(v for v in a.group(2, 3, 4) if v is not None)
                found.append(Link(line(m.start()), value, name == "src"))
    return sorted(found, key=lambda k: k.line)


def slug(heading: str) -> str:
    """GitHub's anchor for a heading's text (github-slugger): lower case, punctuation but - and _
    dropped, each space a -."""
    out = []
    for ch in heading.strip().lower():
        cat = unicodedata.category(ch)
        if ch in " -" or cat[0] in "LMN" or cat == "Pc":
            out.append("-" if ch == " " else ch)
    return "".join(out)


def heading_text(markdown: str) -> str:
    """A heading's text as GitHub renders it: code spans kept verbatim, links as their text,
    HTML tags and emphasis marks dropped."""
    parts, last = [], 0
    for m in CODE_SPAN.finditer(markdown):
        parts.append(_plain(markdown[last:m.start()]))
        parts.append(m.group(2).strip() if m.group(2).strip() else m.group(2))
        last = m.end()
    parts.append(_plain(markdown[last:]))
    return "".join(parts)


def _plain(s: str) -> str:
    s = re.sub(r"!\[([^\]]*)\]\([^)]*\)", "", s)                 # images: not text
    s = re.sub(r"\[([^\]]*)\]\([^)]*\)", r"\1", s)               # links: their text
    s = re.sub(r"\[([^\]]*)\]\[[^\]]*\]", r"\1", s)
    s = re.sub(r"<[^>]+>", "", s)
    s = s.replace("*", "")
    return re.sub(r"_+", lambda m: m.group() if _inside_word(s, m) else "", s)   # _ at a word's edge: emphasis


def _inside_word(s: str, m: re.Match) -> bool:
    return 0 < m.start() and m.end() < len(s) and s[m.start() - 1].isalnum() and s[m.end()].isalnum()


def anchors(text: str) -> set[str]:
    """The anchors GitHub gives a Markdown text: one per heading (a repeated slug gets -1, -2, ...),
    and each <a name=...> / id=...."""
    body, seen = without_code_blocks(text), {}
    lines = body.split("\n")
    headings = []
    for i, line in enumerate(lines):
        m = ATX.match(line)
        if m and not line.lstrip().startswith("#" * 7):
            headings.append(m.group(2) or "")
        elif SETEXT.match(line) and i > 0 and lines[i - 1].strip() and not ATX.match(lines[i - 1]) \
                and not SETEXT.match(lines[i - 1]) and not lines[i - 1].lstrip().startswith((">", "|", "-", "*", "+")):
            headings.append(lines[i - 1].strip())
    out = set()
    for h in headings:
        base = slug(heading_text(h))
        s, n = base, seen.get(base, 0)
        while s in out:
            n += 1
            s = f"{base}-{n}"
        seen[base] = n
        out.add(s)
    for m in TAG.finditer(prose(text)):
        for a in ATTRIBUTE.finditer(m.group(2)):
            if a.group(1).lower() in ("name", "id"):
                out.add(next(v for v in a.group(2, 3, 4) if v is not None))
    return out


def image_problem(path: Path) -> str | None:
    """None for a non-empty image file, else what is wrong with it."""
    if not path.is_file():
        return "not a file"
    with open(path, "rb") as f:
        head = f.read(1024)
    if not head:
        return "empty image"
    if head.startswith(IMAGE_MAGIC) or (head[:4] == b"RIFF" and head[8:12] == b"WEBP"):
        return None
    if b"<svg" in head.lower():
        return None
    if head.startswith(b"version https://git-lfs"):
        return "a Git LFS pointer, not an image"
    return "not an image (unknown magic bytes)"


def check_file(md: Path, repo: Path, _anchors: dict | None = None) -> list[Broken]:
    """The broken links of one Markdown file (its path in the reports relative to repo)."""
    cache = {} if _anchors is None else _anchors
    text = md.read_text(encoding="utf-8")
    name = md.relative_to(repo) if md.is_relative_to(repo) else md
    broken = []
    for link in links(text):
        target = link.target
        if not target or SCHEME.match(target):
            continue
        path_part, _, fragment = target.partition("#")
        path_part = unquote(path_part.partition("?")[0])
        if path_part:
            path = (repo / path_part.lstrip("/")) if path_part.startswith("/") else (md.parent / path_part)
        else:
            path = md
        if not path.exists():
            broken.append(Broken(name, link.line, target, "no such file"))
            continue
        if link.image:
            why = image_problem(path)
            if why:
                broken.append(Broken(name, link.line, target, why))
        if fragment and path.is_file() and path.suffix.lower() in (".md", ".markdown"):
            key = path.resolve()
            if key not in cache:
                cache[key] = anchors(path.read_text(encoding="utf-8"))
            if unquote(fragment) not in cache[key]:
                broken.append(Broken(name, link.line, target, f"no heading #{fragment} in {path.name}"))
    return broken


def check(repo: Path = ROOT, files: list[Path] | None = None) -> list[Broken]:
    """The broken links of README.md and docs/**/*.md (or of files) under repo."""
    cache = {}
    return [b for md in (markdown_files(repo) if files is None else files) for b in check_file(md, repo, cache)]


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    repo = Path(argv[0]).resolve() if argv else ROOT
    files = markdown_files(repo)
    broken = check(repo, files)
    for b in broken:
        print(b)
    n = sum(len(links(f.read_text(encoding="utf-8"))) for f in files)
    print(f"{len(broken)} broken of {n} links in {len(files)} Markdown files", file=sys.stderr)
    return 1 if broken else 0


if __name__ == "__main__":
    sys.exit(main())
