"""One text of every per-cycle rule: the Python objects and the compiled kernel run the same functions.

The block's script, the measures and the participant's eyes keep their per-cycle bookkeeping in
plain functions over state records (:data:`dyrac.experiment.simulation.kernel.SHARED_RULES`). The
equality tests of ``tests/test_batch.py`` compare the engines' results on a few blocks; these
tests hold the structure that makes a second copy impossible: the kernel reaches each rule as the
very function object the Python objects call, and no function of the kernel's own reads a field
of the rules' state records (a rule written again in the kernel would have to).
"""

from __future__ import annotations

import ast
import dataclasses
import inspect
import textwrap
import types
from typing import Any, Callable, Iterator

import numba
import numpy as np

from dyrac.experiment.domain import measures, task
from dyrac.experiment.participants import synthetic
from dyrac.experiment.simulation import kernel as K
from dyrac.experiment.simulation.compiled import RecordRows

#: the Python objects' entry points, each with the rules it must reach
PYTHON_ENTRIES: dict[str, tuple[Callable[..., Any], tuple[Callable[..., Any], ...]]] = {
    "BlockTask.on_cycle": (task.BlockTask.on_cycle, (task.block_watch, task.dwell,
                                                      measures.precision_update,
                                                      measures.dynamic_update)),
    "PrecisionMeasure.update": (measures.PrecisionMeasure.update, (measures.precision_update,)),
    "DynamicMeasure.update": (measures.DynamicMeasure.update, (measures.dynamic_update,)),
    "SyntheticOperator.observe": (synthetic.SyntheticOperator.observe,
                                  (synthetic.eyes_watch, synthetic.fold_finished)),
    "SyntheticOperator.reference": (synthetic.SyntheticOperator.reference, (synthetic.intent_at,)),
}
#: the state records the rules work on
RECORDS = (task.BlockState, measures.PrecisionState, measures.DynamicState, synthetic.EyeState)


def _plain(fn: Any) -> Any:
    return fn.py_func if isinstance(fn, numba.core.registry.CPUDispatcher) else fn


def _codes(code: types.CodeType) -> Iterator[types.CodeType]:
    yield code
    for c in code.co_consts:
        if isinstance(c, types.CodeType):
            yield from _codes(c)


def reached(entry: Callable[..., Any]) -> dict[int, Any]:
    """Every Python function ``entry`` calls by a global name, directly or through the functions
    it calls (compiled ones as their Python text), keyed by identity."""
    out: dict[int, Any] = {}
    todo = [_plain(entry)]
    while todo:
        fn = todo.pop()
        if id(fn) in out or not isinstance(fn, types.FunctionType):
            continue
        out[id(fn)] = fn
        g = fn.__globals__
        for code in _codes(fn.__code__):
            for name in code.co_names:
                obj = g.get(name)
                if obj is not None:
                    obj = _plain(obj)
                    if isinstance(obj, types.FunctionType):
                        todo.append(obj)
                    elif isinstance(obj, type) and obj.__module__.startswith("dyrac."):
                        todo.extend(f for f in vars(obj).values() if isinstance(f, types.FunctionType))
    return out


def test_the_kernel_compiles_the_very_rules_the_python_objects_call():
    kernel = reached(K.advance)
    for rule in K.SHARED_RULES:
        assert not isinstance(rule, numba.core.registry.CPUDispatcher), rule  # the plain text
        assert id(rule) in kernel, f"the kernel does not run {rule.__qualname__}"
    for name, (entry, rules) in PYTHON_ENTRIES.items():
        python = reached(entry)
        for rule in rules:
            assert id(rule) in python, f"{name} does not run {rule.__qualname__}"
            assert id(rule) in kernel and rule in K.SHARED_RULES, rule.__qualname__


def _attributes(fn: Any) -> set[str]:
    tree = ast.parse(textwrap.dedent(inspect.getsource(fn)))
    return {n.attr for n in ast.walk(tree) if isinstance(n, ast.Attribute)}


def test_no_function_of_the_kernel_keeps_a_copy_of_a_rule():
    fields = {f.name for cls in RECORDS for f in dataclasses.fields(cls)}
    own = [fn for fn in reached(K.advance).values() if fn.__module__ == K.__name__]
    assert own, "the kernel's own functions were not found"
    for fn in own:
        assert not _attributes(fn) & fields, (
            f"{fn.__qualname__} reads {sorted(_attributes(fn) & fields)}: a rule's state is the "
            "business of the rule's own function (SHARED_RULES), not of the kernel")


def test_a_record_moves_whole_between_an_object_and_its_lane_row():
    rows = RecordRows(measures.PrecisionState, 3)
    assert rows.names == tuple(f.name for f in dataclasses.fields(measures.PrecisionState))
    s = measures.PrecisionState(0.5, 0.3, 0.01, 0.03, 0.03, 0.5, t_onset=0.62, itae=1e-3,
                                settled=True)
    rows.put(1, s)
    back = measures.PrecisionState(0.0, 0.0, 0.0, 1.0, 1.0, 1.0)
    rows.get(1, back)
    assert back == s or all(  # NaN fields compare unequal: compare them as NaN
        (a == b) or (np.isnan(a) and np.isnan(b)) for a, b in zip(dataclasses.astuple(back),
                                                                     dataclasses.astuple(s)))
    assert rows.rows[0]["t_jump"] == 0.0 and rows.rows[1]["settled"]


def test_every_record_field_has_a_kernel_type():
    for cls in RECORDS:
        dtype = K.record_dtype(cls)
        assert dtype.names == tuple(f.name for f in dataclasses.fields(cls))
