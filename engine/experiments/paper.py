"""The paper's published figures, in one place.

Tosi, David, Bruyninckx, "DOF Decoupling Task Graph Model: Reducing the Complexity of
Touch-Based Active Sensing", Robotics 4(2), 2015 (the text: paper/dof_decoupling_task_graph.txt).
Reports lay our benches beside these numbers; nothing else reads them.
"""

from __future__ import annotations

CITATION = (
    'Tosi, David, Bruyninckx, "DOF Decoupling Task Graph Model: Reducing the Complexity of '
    'Touch-Based Active Sensing", Robotics 4(2), 2015'
)

# Table 2 (Section 7.1): localization error on a real robot, 3 DOF, initial uncertainty
# (0.1 m, 0.1 m, 1 rad), random face touches, stop at 80 % within 5 mm. e = mean error norm,
# sigma_e = its standard deviation, both in metres.
TABLE2 = {
    "Obj_SR": {
        "object": "solid rectangle",
        "size_m": "0.15 x 0.15 x 0.1",
        "faces": 12,
        "e_m": 0.005,
        "sigma_e_m": 0.0025,
    },
    "Obj_VB": {"object": "v-block", "size_m": "0.175 x 0.15 x 0.05", "faces": 188, "e_m": 0.0043, "sigma_e_m": 0.0034},
    "Obj_CB": {
        "object": "cylinder-box",
        "size_m": "0.35 x 0.125 x 0.08",
        "faces": 376,
        "e_m": 0.0053,
        "sigma_e_m": 0.0052,
    },
    "Obj_ET": {
        "object": "ergonomics test mock-up",
        "size_m": "0.44 x 0.14 x 0.14",
        "faces": 1877,
        "e_m": 0.0073,
        "sigma_e_m": 0.0048,
    },
}
# our task name -> the paper's object (feature_part is our stand-in for the mock-up, whose
# mesh is not published: the same 0.44 m length, a part with features on its faces)
TABLE2_TASKS = {
    "table2_solid_rectangle": "Obj_SR",
    "table2_v_block": "Obj_VB",
    "table2_cylinder_box": "Obj_CB",
    "table2_feature_part": "Obj_ET",
}

# Table 3 (Section 7.3): v-block, initial uncertainty (0.1 m, 0.1 m, 1 rad); mean task-execution
# time t_tot and mean time to the second contact t_2nd, in seconds.
TABLE3 = {
    "act_reason": {"name": "Act-Reason", "t_tot_s": 40.1, "t_2nd_s": 8.7},
    "entropy_min": {"name": "H Min.", "t_tot_s": 61.0, "t_2nd_s": 12.0},
    "random": {"name": "Random", "t_tot_s": 54.0, "t_2nd_s": 8.4},
}
TABLE3_TASKS = {
    "table3_v_block_act_reason": "act_reason",
    "table3_v_block_entropy": "entropy_min",
    "table3_v_block_random": "random",
}

# Fig. 8 (Section 7.2): 15 trials of the DOF-decoupled v-block task, all under 120 s.
FIG8 = {"trials": 15, "max_time_s": 120.0}
# Fig. 9: progress (Eq. 28) against time, fixed action space against act-reason; published as
# a plot only (no numbers to compare against).
