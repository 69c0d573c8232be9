"""Result tables: Table 1a/4's feature-matching table and a Markdown formatter.

A table is a ``list[dict]``: one dict per row, the keys are the columns (in order). Tables
are data; :func:`format_markdown` prints any of them (Table 1a/4 here, Table 2 from
:func:`neural_samm.eval.table2`, Table 1b's ``mean ± std`` cells from
:func:`format_mean_std`).
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Mapping, Sequence

import numpy as np
from torch import Tensor

from ._checks import as_vector

__all__ = [
    "FEATURE_TABLE_COLUMNS",
    "TOTAL_ROW",
    "feature_matching_table",
    "format_markdown",
    "format_mean_std",
]

#: Columns of :func:`feature_matching_table` (Table 4 of the paper, Appendix C).
FEATURE_TABLE_COLUMNS = ("feature", "mu_E", "mu_pi", "w_true", "w_recovered", "w_true*mu_E",
                         "w_true*mu_pi")
#: The ``feature`` entry of the totals row.
TOTAL_ROW = "total"


def _vector(x, name: str) -> Tensor:
    return as_vector(x, name, "a feature vector [k]")


def feature_matching_table(names: Sequence[str], expert_mu, learner_mu, true_w,
                           recovered_w) -> list[dict]:
    """The feature-expectation matching table of Table 1a / Table 4.

    One row per feature with the columns of Table 4: ``feature``, ``mu_E`` (the expert's
    feature expectation), ``mu_pi`` (the learner's, mu_{pi_eps}), ``w_true`` (w*),
    ``w_recovered`` (w_eps), ``w_true*mu_E`` (w*_j mu_E,j) and ``w_true*mu_pi``
    (w*_j mu_pi,j). A last row (``feature == "total"``) holds the sums of the two product
    columns, <w*, mu_E> and <w*, mu_pi>, the two sides of Eq. 12; its other cells are
    ``None``.

    Which expectations to pass (actual, Eq. 10, or believed, Eq. 11) is the caller's
    choice; the paper's Table 4 headers say actual (mu_{pi o nu*}).

    Args:
        names: ``k`` feature names.
        expert_mu, learner_mu, true_w, recovered_w: ``[k]`` each.

    Returns:
        ``k + 1`` dicts with the keys :data:`FEATURE_TABLE_COLUMNS` (Python floats).

    Examples:
        >>> rows = feature_matching_table(["goal", "danger"], [0.5, 0.1], [0.4, 0.2],
        ...                               [1.0, -1.0], [0.8, -0.6])
        >>> rows[-1]["w_true*mu_E"], rows[-1]["w_true*mu_pi"]
        (0.4, 0.2)
    """
    names = [str(n) for n in names]
    vectors = {"expert_mu": _vector(expert_mu, "expert_mu"),
               "learner_mu": _vector(learner_mu, "learner_mu"),
               "true_w": _vector(true_w, "true_w"),
               "recovered_w": _vector(recovered_w, "recovered_w")}
    k = len(names)
    for name, v in vectors.items():
        if v.shape[0] != k:
            raise ValueError(f"{name} has {v.shape[0]} entries, but {k} feature names were "
                             "given; all must be [k]")
    if len(set(names)) != k:
        raise ValueError(f"feature names must be unique, got {names}")
    mu_e, mu_pi = vectors["expert_mu"], vectors["learner_mu"]
    w, w_rec = vectors["true_w"], vectors["recovered_w"]
    prod_e, prod_pi = w * mu_e, w * mu_pi
    rows = [
        {"feature": names[j], "mu_E": float(mu_e[j]), "mu_pi": float(mu_pi[j]),
         "w_true": float(w[j]), "w_recovered": float(w_rec[j]),
         "w_true*mu_E": float(prod_e[j]), "w_true*mu_pi": float(prod_pi[j])}
        for j in range(k)
    ]
    total = dict.fromkeys(FEATURE_TABLE_COLUMNS)
    total.update({"feature": TOTAL_ROW, "w_true*mu_E": float(w @ mu_e),
                  "w_true*mu_pi": float(w @ mu_pi)})
    rows.append(total)
    return rows


# ---------------------------------------------------------------- formatting

def _scalar(value):
    """Unwrap 0-d tensors and numpy scalars to Python numbers."""
    if isinstance(value, Tensor):
        if value.numel() != 1:
            raise ValueError(f"a table cell must be a scalar, got a tensor of shape "
                             f"{tuple(value.shape)}")
        return value.item()
    if isinstance(value, np.generic):
        return value.item()
    return value


def _is_number(value) -> bool:
    return isinstance(value, numbers.Real) and not isinstance(value, bool)


def _format_float(x: float, floatfmt: str) -> str:
    s = format(x, floatfmt)
    if s.startswith("-") and math.isfinite(x) and float(s) == 0.0:
        s = s[1:]  # "-0.00" -> "0.00"
    return s


def _cell(value, floatfmt: str, missing: str) -> str:
    value = _scalar(value)
    if value is None:
        return missing
    if isinstance(value, bool):
        return str(value)
    if isinstance(value, numbers.Integral):
        return str(int(value))
    if isinstance(value, numbers.Real):
        return _format_float(float(value), floatfmt)
    return str(value).replace("|", "\\|").replace("\n", " ")


def format_markdown(rows: Sequence[Mapping], columns: Sequence[str] | None = None,
                    floatfmt: str = ".2f", *, missing: str = "-") -> str:
    """A GitHub-flavoured Markdown table of ``rows``.

    Cells: floats with ``floatfmt`` (``-0.00`` is written ``0.00``), ints as ints, ``None``
    (or a missing key) as ``missing``, anything else with ``str`` (``|`` escaped). Columns
    whose cells are all numbers (or missing) are right-aligned, others left-aligned; every
    column is padded to its widest cell so the raw text lines up.

    Args:
        rows: the table, one mapping per row.
        columns: the columns to print, in order (default: the keys of all rows, in the order
            they first appear).
        floatfmt: a format spec for floats (``".2f"``, ``".3g"``).
        missing: the text of an empty cell (the paper's Table 2 writes ``-``).

    Returns:
        The table, lines joined with ``"\\n"``, no trailing newline.

    Examples:
        >>> print(format_markdown([{"metric": "PCC", "value": 0.8412}]))
        | metric | value |
        | ------ | ----: |
        | PCC    |  0.84 |
    """
    rows = list(rows)
    for i, row in enumerate(rows):
        if not isinstance(row, Mapping):
            raise ValueError(f"rows[{i}] must be a mapping (column -> value), got "
                             f"{type(row).__name__}")
    if columns is None:
        columns = list(dict.fromkeys(key for row in rows for key in row))
    columns = [str(c) for c in columns]
    if not columns:
        raise ValueError("format_markdown: no columns to print (empty rows and no columns)")
    try:
        format(1.0, floatfmt)
    except (ValueError, TypeError) as e:
        raise ValueError(f"floatfmt {floatfmt!r} is not a float format spec: {e}") from e
    cells = [[_cell(row.get(c), floatfmt, missing) for c in columns] for row in rows]
    numeric = [all(_scalar(row.get(c)) is None or _is_number(_scalar(row.get(c)))
                   for row in rows) for c in columns]
    header = [c.replace("|", "\\|") for c in columns]
    widths = [max(3, len(h), *(len(r[j]) for r in cells)) for j, h in enumerate(header)]

    def line(parts: Sequence[str]) -> str:
        return "| " + " | ".join(parts) + " |"

    def pad(text: str, j: int) -> str:
        return text.rjust(widths[j]) if numeric[j] else text.ljust(widths[j])

    out = [line([h.ljust(widths[j]) for j, h in enumerate(header)]),
           line(["-" * (widths[j] - 1) + ":" if numeric[j] else "-" * widths[j]
                 for j in range(len(columns))])]
    out += [line([pad(text, j) for j, text in enumerate(r)]) for r in cells]
    return "\n".join(out)


def format_mean_std(values, floatfmt: str = ".2f", *, ddof: int = 1) -> str:
    """``"mean ± std"`` of repeated runs, as in Table 1b (``"0.91 ± 0.12"``).

    Args:
        values: a 1-D sequence, array or tensor of numbers (one per seed).
        floatfmt: format spec of both numbers.
        ddof: delta degrees of freedom of the standard deviation (1: the sample std).

    Returns:
        The string. With ``len(values) <= ddof`` the std is undefined and printed ``nan``;
        ``nan`` entries propagate to both numbers (filter them first if wanted).

    Raises:
        ValueError: empty or non-1-D ``values``, or ``ddof < 0``.

    Examples:
        >>> format_mean_std([0.8, 1.0])
        '0.90 ± 0.14'
    """
    x = as_vector(values, "values", "a non-empty 1-D sequence")
    if x.numel() == 0:
        raise ValueError("values must be a non-empty 1-D sequence, got shape (0,)")
    if isinstance(ddof, bool) or not isinstance(ddof, int) or ddof < 0:
        raise ValueError(f"ddof must be an int >= 0, got {ddof!r}")
    mean = float(x.mean())
    n = x.numel()
    std = math.nan if n <= ddof else float(((x - x.mean()) ** 2).sum() / (n - ddof)) ** 0.5
    return f"{_format_float(mean, floatfmt)} ± {_format_float(std, floatfmt)}"
