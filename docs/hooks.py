"""MkDocs hooks of this site (mkdocs.yml, ``hooks:``).

The package's docstrings cross-reference in Sphinx's roles (``:func:`rollout```), which
mkdocstrings renders as the role's name before the code.  This hook keeps the code and drops the
role name, so the API reference reads ``rollout`` where the source says :func:`rollout`.
"""

import re

ROLE = re.compile(r":(?:py:)?(?:func|meth|mod|class|data|attr|obj|exc|const|term):(?=<code>)")


def on_page_content(html, page, config, files):
    return ROLE.sub("", html)
