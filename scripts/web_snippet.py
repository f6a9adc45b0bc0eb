"""Write cdrf_bake/web/cdrf_snippet.js from the shader templates (run after changing shaders/*.in).

    python scripts/web_snippet.py

tests/test_web.py fails while the committed file differs from what this writes.
"""

from pathlib import Path

from cdrf_bake.core.files import write_text
from cdrf_bake.render.view import WEB_DIR, snippet_module

if __name__ == "__main__":
    write_text(WEB_DIR / "cdrf_snippet.js", snippet_module())
    print(f"wrote {Path(WEB_DIR / 'cdrf_snippet.js').relative_to(Path.cwd()) if WEB_DIR.is_relative_to(Path.cwd()) else WEB_DIR}")
