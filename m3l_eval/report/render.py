"""Text renderings of report tables: Markdown, LaTeX (booktabs) and HTML, with significance marks.

Marks are set from multiplicity-corrected p-values only: ``*`` when the Holm-adjusted p-value is
<= alpha (family-wise error), ``†`` when only the Benjamini-Hochberg-adjusted one is (false
discovery rate). A raw p-value below alpha earns no mark.
"""

from __future__ import annotations

import html
import math

import pandas as pd

HOLM_MARK, BH_MARK = "*", "†"


def _nan(value) -> bool:
    return value is None or (isinstance(value, float) and math.isnan(value))


def fmt_rate(value, digits: int = 1) -> str:
    return "-" if _nan(value) else f"{100 * value:.{digits}f}%"


def fmt_prop(value, digits: int = 3) -> str:
    return "-" if _nan(value) else f"{value:.{digits}f}"


def fmt_ci(low, high, pct: bool = True) -> str:
    if _nan(low) or _nan(high):
        return "-"
    return f"[{fmt_rate(low)}, {fmt_rate(high)}]" if pct else f"[{fmt_prop(low)}, {fmt_prop(high)}]"


def fmt_p(value) -> str:
    if _nan(value):
        return "-"
    if value < 0.001:
        return "<0.001"
    return f"{value:.3f}"


def fmt_num(value, digits: int = 3) -> str:
    return "-" if _nan(value) else f"{value:.{digits}g}"


def mark(holm_significant, bh_significant) -> str:
    if bool(holm_significant):
        return HOLM_MARK
    if bool(bh_significant):
        return BH_MARK
    return ""


# ---- Markdown ------------------------------------------------------------------------------------

def markdown_table(frame: pd.DataFrame) -> str:
    if frame.empty:
        return "_(none)_"
    header = "| " + " | ".join(str(c) for c in frame.columns) + " |"
    rule = "|" + "|".join("---" for _ in frame.columns) + "|"
    body = ["| " + " | ".join(str(v).replace("|", "\\|") for v in row) + " |" for row in frame.itertuples(index=False)]
    return "\n".join([header, rule, *body])


# ---- LaTeX ---------------------------------------------------------------------------------------

_LATEX_ESCAPES = {"\\": r"\textbackslash{}", "&": r"\&", "%": r"\%", "$": r"\$", "#": r"\#", "_": r"\_",
                  "{": r"\{", "}": r"\}", "~": r"\textasciitilde{}", "^": r"\textasciicircum{}",
                  "<": r"\textless{}", ">": r"\textgreater{}"}


def latex_escape(text) -> str:
    text = str(text).replace("<=", "\x01").replace(">=", "\x02")
    out = "".join(_LATEX_ESCAPES.get(ch, ch) for ch in text)
    out = out.replace("\x01", r"$\le$").replace("\x02", r"$\ge$")
    return out.replace(BH_MARK, r"\textsuperscript{\dag}").replace("±", r"$\pm$").replace("−", "-")


def latex_table(frame: pd.DataFrame, caption: str, label: str) -> str:
    """A booktabs table (``\\usepackage{booktabs}``); cells are strings (a trailing ``*`` / ``†``
    becomes a superscript mark)."""
    def cell(value) -> str:
        text = str(value)
        if text.endswith(HOLM_MARK) and text != HOLM_MARK:
            return latex_escape(text[:-1]) + r"\textsuperscript{*}"
        return latex_escape(text)

    align = "l" * min(3, len(frame.columns)) + "r" * max(0, len(frame.columns) - 3)
    # The file says what it needs, so a paper that \input's it fails with a hint rather than a bare
    # "Undefined control sequence \toprule".
    lines = [r"% m3l-eval table: needs \usepackage{booktabs} (\toprule, \midrule, \bottomrule)",
             r"\begin{table}[t]", r"\centering", r"\small", rf"\caption{{{latex_escape(caption)}}}",
             rf"\label{{{label}}}", rf"\begin{{tabular}}{{{align}}}", r"\toprule",
             " & ".join(latex_escape(c) for c in frame.columns) + r" \\", r"\midrule"]
    for row in frame.itertuples(index=False):
        lines.append(" & ".join(cell(v) for v in row) + r" \\")
    if frame.empty:
        lines.append(r"\multicolumn{%d}{c}{(none)} \\" % max(1, len(frame.columns)))
    lines += [r"\bottomrule", r"\end{tabular}", r"\end{table}", ""]
    return "\n".join(lines)


# ---- HTML ----------------------------------------------------------------------------------------

CSS = """body{font-family:system-ui,sans-serif;max-width:1200px;margin:2em auto;padding:0 1em;color:#222}
table{border-collapse:collapse;font-size:12px;margin:.5em 0 1.5em}th,td{border:1px solid #ccc;padding:2px 6px}
th{background:#f3f3f3}td{text-align:right}td:first-child,td:nth-child(2){text-align:left}
img{max-width:100%;border:1px solid #eee;margin:.5em 0}code{background:#f5f5f5;padding:0 3px}
.note{color:#7a4b00;background:#fff6e5;padding:.4em .8em;border-left:3px solid #f0a000}"""


def html_table(frame: pd.DataFrame) -> str:
    if frame.empty:
        return "<p><em>(none)</em></p>"
    return frame.to_html(index=False, escape=True, border=0)


def html_page(title: str, blocks: list[str]) -> str:
    return ("<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\">"
            f"<title>{html.escape(title)}</title><style>{CSS}</style></head><body>\n"
            + "\n".join(blocks) + "\n</body></html>\n")
