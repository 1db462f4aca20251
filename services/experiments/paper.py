"""The paper's tables, the one home of their numbers (Franzese et al., ILoSA, IROS 2021, §IV; REFERENCE.md §3).

Every table is metric → (max, mean, min) as the paper prints it; efficiencies are shares (0..1) except in
Table IV, which the paper gives in percent; times in s, errors in m.
"""

from __future__ import annotations

#: Table I, unplugging from a single demonstration
TABLE_I_SINGLE = {
    "demo_time_s": (8.00, 6.73, 5.67),
    "feedback_time_s": (3.47, 1.96, 1.27),
    "data_efficiency": (0.9706, 0.9536, 0.9286),
    "goal_error_m": (0.016, 0.009, 0.003),
}
#: Table I, unplugging from three demonstrations at different heights
TABLE_I_MULTI = {
    "demo_time_s": (28.27, 23.84, 21.40),
    "feedback_time_s": (2.13, 1.61, 1.40),
    "data_efficiency": (0.9706, 0.9610, 0.9565),
    "goal_error_m": (0.030, 0.014, 0.008),
}
#: Table II, goal error of the unplug policy under random disturbances, with and without the prior
TABLE_II = {
    "goal_error_without_prior_m": (0.756, 0.337, 0.073),
    "goal_error_with_prior_m": (0.040, 0.033, 0.019),
}
#: Table III, pushing a box
TABLE_III = {
    "demo_time_s": (6.80, 5.23, 4.47),
    "feedback_time_s": (4.53, 4.16, 3.87),
    "data_efficiency": (0.9857, 0.9582, 0.9000),
    "goal_error_m": (0.016, 0.008, 0.001),
}
#: Table IV, cleaning a whiteboard ("Orig." and "Adap." under an obstacle); efficiency in percent
TABLE_IV = {
    "demo_time_s": (18.27, 16.81, 15.20),
    "feedback_time_s": (6.4, 4.81, 3.53),
    "adapt_feedback_time_s": (8.0, 5.57, 3.27),
    "data_efficiency_pct": (100.0, 98.54, 94.51),
    "adapt_data_efficiency_pct": (91.67, 83.14, 73.47),
    "consistency_m": (0.004, 0.003, 0.003),
    "adapt_consistency_m": (0.004, 0.003, 0.003),
}
#: Table V, plug insertion by fifteen non-expert users
TABLE_V = {
    "feedback_time_s": (17.49, 4.72, 1.22),
    "total_time_s": (193.85, 95.84, 54.46),
    "rounds_of_correction": (6, 2.07, 1),
}
