"""The short HTML pages of ``servo-design simulate`` and ``identify``: one base template, one style."""
from __future__ import annotations

from .render import TEMPLATES


def page(template: str, **context) -> str:
    """Render ``templates/<template>`` (it extends page.html.j2) with Jinja2, autoescaped, strict."""
    import jinja2
    env = jinja2.Environment(loader=jinja2.FileSystemLoader(str(TEMPLATES)), autoescape=True,
                             undefined=jinja2.StrictUndefined)
    return env.get_template(template).render(**context)
