"""mkdocs hook: the figures the pages show from the results folders of the repository.

The pages link their figures as ``../sweeps/results/X.png``, the path that holds in the
repository (and on a code host's rendering of ``docs/``). mkdocs only serves files under
``docs/``, so this hook adds each such figure to the site under ``_repo/`` and points the
page's link there; the figures stay in one place, next to the numbers they plot.
"""

import re
from pathlib import Path

from mkdocs.structure.files import File

ROOT = Path(__file__).resolve().parents[1]
FIGURE = re.compile(r"\]\(\.\./([^)\s]+\.png)\)")


def on_files(files, config):
    docs = Path(config["docs_dir"])
    for page in docs.glob("*.md"):
        for rel in FIGURE.findall(page.read_text()):
            uri = f"_repo/{rel}"
            if files.get_file_from_path(uri) is None and (ROOT / rel).is_file():
                files.append(File.generated(config, uri, abs_src_path=str(ROOT / rel)))
    return files


def on_page_markdown(markdown, page, config, files):
    if "/" in page.file.src_uri:  # the figures are linked from the top-level pages only
        return markdown
    return FIGURE.sub(lambda m: f"](_repo/{m.group(1)})", markdown)
