"""mkdocs hooks of the user guide: the generated reference pages (lstmac._docs)."""

from __future__ import annotations

from mkdocs.structure.files import File


def on_files(files, config):
    from lstmac._docs import cli_reference, config_reference

    for path, text in (("reference/config.md", config_reference()), ("reference/cli.md", cli_reference())):
        files.append(File.generated(config, path, content=text))
    return files
