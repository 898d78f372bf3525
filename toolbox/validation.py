"""Validation helpers of every package (vectors, integers, ranks, weights, bounds, references).

This is the public name of :mod:`identification.validation`: the helpers live there because
:mod:`models`, :mod:`identification` and :mod:`toolbox` all use them and only
:mod:`identification` can be imported by the other two without a cycle
(``toolbox -> identification``, ``models -> identification``). Import them from here.
"""
from identification.validation import (as_array, as_bounds, as_vector, as_weight, check_bound_order,
                                       check_exogenous, check_fraction, check_int, check_positive_weight,
                                       check_sampling_time, chosen_weight, input_bounds,
                                       numerical_rank, previous_input, rank_and_gap, references)

__all__ = ["as_vector", "check_int", "numerical_rank", "rank_and_gap", "as_weight", "as_bounds",
           "check_bound_order", "as_array", "chosen_weight", "check_exogenous", "check_positive_weight",
           "check_fraction", "references", "previous_input", "check_sampling_time", "input_bounds"]
