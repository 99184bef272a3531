"""The user-facing docs speak of the project alone: no machine's absolute paths, no package-registry host names,
no history of their own writing (numbered work periods), links that resolve, and a README that stays a manual
(at most 15 KB). Each rule has a planted case that it must catch."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
README_LIMIT = 15 * 1024

#: An absolute path of some machine: /work/..., /tmp/..., /home/..., /opt/..., a Windows drive. Not matched
#: inside a word or a relative path (docs/..., runs/pipeline/...), nor a URL's path (after "//" or a host).
ABSOLUTE_PATH = re.compile(r"(?<![\w.:/~-])(?:/(?:work|tmp|home|root|opt|mnt|srv|Users|var/tmp|private)/[\w.-]"
                           r"|[A-Z]:\\[\w])")
#: Host names of package registries and mirrors (the docs name packages, not where this machine got them).
REGISTRY_HOST = re.compile(r"\b(?:pypi\.org|files\.pythonhosted\.org|download\.pytorch\.org|registry\.npmjs\.org"
                           r"|deb\.debian\.org|security\.debian\.org|archive\.ubuntu\.com|packages\.ros\.org"
                           r"|repo\.ros2\.org|conda\.anaconda\.org|[\w-]+\.(?:internal|lan|localdomain))\b", re.I)
#: A numbered work period or the writers' own sessions ("round 12", "rounds 11-20", "session 3",
#: "work period 2", "sprint 4"), or the virtual machine a figure ran on named as such.
WORK_PERIOD = re.compile(r"(?<!-)\b(?:rounds?|sessions?|work periods?|sprints?)\s+\d+\b"
                         r"|\b(?:this|last|previous|next|earlier|that|same) (?:round|session|sprint)\b"
                         r"|\bVMs?\b", re.I)
LINK = re.compile(r"\]\(([^)\s]+)\)")


def doc_files() -> list[Path]:
    return [ROOT / "README.md"] + sorted((ROOT / "docs").rglob("*.md"))


def findings(text: str) -> list[str]:
    """What a doc must not say: (kind, the matched text) per hit, in order."""
    out = []
    for kind, pattern in (("absolute path", ABSOLUTE_PATH), ("registry host", REGISTRY_HOST),
                          ("work period", WORK_PERIOD)):
        out += [f"{kind}: {m.group(0)!r}" for m in pattern.finditer(text)]
    return out


def broken_links(doc: Path) -> list[str]:
    """Relative links of a markdown file whose file does not exist (anchors and URLs are not checked)."""
    bad = []
    for target in LINK.findall(doc.read_text()):
        if re.match(r"^[a-z]+:", target) or target.startswith("#"):
            continue
        path = target.split("#", 1)[0]
        if path and not (doc.parent / path).exists():
            bad.append(target)
    return bad


def test_docs_name_no_machine_paths_registries_or_work_periods():
    problems = []
    for doc in doc_files():
        for n, line in enumerate(doc.read_text().splitlines(), 1):
            problems += [f"{doc.relative_to(ROOT)}:{n}: {f}" for f in findings(line)]
    assert not problems, "\n".join(problems)


@pytest.mark.parametrize("planted", [
    "the models in /work/main/runs/pipeline", "cloned to /tmp/fresh-check", "see /home/user/visirl",
    "wheels from /opt/wheels", "C:\\Users\\me\\visirl", "pip install from pypi.org", "an index at mirror.internal",
    "measured in round 12", "Rounds 11-20's machine", "as in session 3", "work period 2",
    "on the slower VM", "this round's agents",
])
def test_a_planted_finding_is_caught(planted):
    assert findings(f"Some text, {planted}, more text."), planted


@pytest.mark.parametrize("fine", [
    "runs/pipeline/models", "docs/benchmarks.md#points-frame", "https://github.com/ros2/rclpy/issues/1",
    "`src/visirl_bringup/config/pipeline.yaml`", "a round trip through the graph", "round the cube",
    "rounded to 2 cm", "the hand stops 3 cm above it", "100 sessions of the user", "`--workers 2`", "sensor_msgs/CameraInfo",
    "frame_id: panda_link0/tmp", "ws://localhost:8765",
])
def test_ordinary_text_is_not_a_finding(fine):
    assert not findings(fine), fine


def test_readme_is_a_manual_of_at_most_15_kb():
    size = len((ROOT / "README.md").read_bytes())
    assert size <= README_LIMIT, f"README.md is {size} bytes (at most {README_LIMIT}): move detail to docs/"


def test_readme_has_the_manual_sections():
    text = (ROOT / "README.md").read_text()
    heads = [h.strip().lower() for h in re.findall(r"^##\s+(.+)$", text, re.M)]
    for needed in ("quickstart", "results", "troubleshooting", "what a policy may see", "documentation"):
        assert any(h.startswith(needed) for h in heads), f"README.md has no '## {needed}' section: {heads}"


def test_relative_links_in_the_docs_resolve():
    bad = [f"{doc.relative_to(ROOT)}: {t}" for doc in doc_files() for t in broken_links(doc)]
    assert not bad, "\n".join(bad)


def heading_anchors(doc: Path) -> list[str]:
    """The anchors of a markdown file's headings in order, as GitHub makes them (lower case, punctuation
    dropped, spaces to hyphens)."""
    return [re.sub(r"[^\w\- ]", "", h.strip().lower()).replace(" ", "-")
            for h in re.findall(r"^#+\s+(.+)$", doc.read_text(), re.M)]


def anchors(doc: Path) -> set[str]:
    return set(heading_anchors(doc))


def test_links_to_headings_resolve():
    bad = []
    for doc in doc_files():
        for target in LINK.findall(doc.read_text()):
            if re.match(r"^[a-z]+:", target) or "#" not in target:
                continue
            path, anchor = target.split("#", 1)
            dest = doc.parent / path if path else doc
            if dest.suffix == ".md" and dest.is_file() and anchor not in anchors(dest):
                bad.append(f"{doc.relative_to(ROOT)}: {target}")
    assert not bad, "\n".join(bad)


def duplicate_headings(doc: Path) -> list[str]:
    """Heading anchors that a markdown file has more than once (a link to one reaches the first)."""
    seen = heading_anchors(doc)
    return sorted({a for a in seen if seen.count(a) > 1})


def test_benchmark_entries_and_manual_headings_are_unique():
    docs = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
    bad = [f"{d.relative_to(ROOT)}: {a}" for d in docs for a in duplicate_headings(d)]
    assert not bad, "\n".join(bad)


def test_a_planted_broken_anchor_is_found(tmp_path):
    doc = tmp_path / "x.md"
    doc.write_text("## The live graph\n\n[ok](#the-live-graph) [gone](#the-dead-graph)\n")
    assert anchors(doc) == {"the-live-graph"}
    doc.write_text("### seeds\n\n### pipeline-report\n\nold\n\n### Pipeline report\n")
    assert duplicate_headings(doc) == ["pipeline-report"]


def test_every_experiment_note_is_in_the_index():
    index = (ROOT / "docs" / "experiments" / "README.md").read_text()
    notes = sorted(p.name for p in (ROOT / "docs" / "experiments").glob("*.md") if p.name != "README.md")
    missing = [n for n in notes if f"]({n})" not in index]
    assert not missing, f"docs/experiments/README.md does not list {missing}"


def test_a_planted_broken_link_is_found(tmp_path):
    doc = tmp_path / "x.md"
    doc.write_text("[ok](x.md) [gone](missing.md#a) [web](https://example.com/y.md) [here](#anchor)")
    assert broken_links(doc) == ["missing.md#a"]
