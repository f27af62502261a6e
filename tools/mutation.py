"""Mutation testing of ehas, one module at a time, with mutmut (>= 3).

mutmut copies the code it mutates into ``mutants/`` and imports it from there, so it needs
the import layout (``ehas/design/lyapunov.py``), while this repository maps the folders
``models/``, ``design/`` and ``solvers/`` onto ``ehas.*`` by ``package-dir``.  For every
module this script therefore assembles a throw-away tree under ``--work`` (default
``/tmp/ehas-mutation``)::

    <work>/<module>/ehas/...            ehas/, with models/, design/, solvers/ inside
    <work>/<module>/tests/...           the test files that cover the module (and tests/data)
    <work>/<module>/pyproject.toml      [tool.mutmut] for that module alone

runs ``mutmut run`` there (with ``functions`` given: only the mutants of those
functions) and writes a JSON summary per module: killed, survived, timeout, no tests, and
the names of the survivors (``mutmut show <name>`` in that folder prints the diff).

Usage::

    python tools/mutation.py [--work DIR] [--max-children N] MODULE [MODULE ...]
    python tools/mutation.py --list

``make mutation`` runs the modules of :data:`DEFAULT_RUN`.  It is slow (minutes per module
on two cores) and is not part of ``make test``; the scores are recorded in
docs/testing/mutation.md.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

PACKAGE_DIRS = {"ehas": "ehas", "ehas/models": "models", "ehas/design": "design",
                "ehas/solvers": "solvers"}
"""Import path -> folder in this repository (pyproject ``package-dir``)."""


@dataclass(frozen=True)
class Target:
    """One mutation run: the file mutated, the tests run against it and, optionally, the
    functions whose mutants are tried (mutmut's ``x_<function>__mutmut_*`` names; a method
    is ``Class.method``, mutmut's ``xǁClassǁmethod__mutmut_*``).  A test is a file or a
    pytest node id (``file::test``)."""

    source: str
    tests: tuple[str, ...]
    functions: tuple[str, ...] = ()


_QP_REST_NUMERIC = ("discretize_zoh", "stage_weights", "discrete_lqr", "QPMPC._reduce",
                    "QPMPC._theta_reduction", "QPMPC._violations", "QPMPC._rollout",
                    "_as_matrix", "_as_vector", "_check_finite", "_check_psd")
"""The numeric part of ``qp-mpc-rest``, measured first (``qp-mpc-rest-numeric``)."""
_QP_REST_SETTINGS = ("MPCWeights.__post_init__", "MPCConstraints.__post_init__",
                     "MPCSettings.__post_init__", "_osqp_accepts", "_frozen",
                     "MPCSolution.__init__", "MPCSolution._of_step", "MPCSolution._fill",
                     "StepBackend.reset", "StepBackend.step", "_limits")
"""The settings classes' checks (with ``_limits``, the input and rate limits' check), OSQP's
vector check, the solution object and the step backend's protocol
(``qp-mpc-rest-settings``)."""
_QP_REST_SETUP = ("QPMPC.__init__", "QPMPC.attach_step", "QPMPC.first_move_map",
                  "QPMPC._setup_daqp", "QPMPC._daqp_cold", "QPMPC._daqp_vectors",
                  "QPMPC._setup_osqp", "QPMPC._vectors_reduced", "QPMPC.qp_matrices",
                  "QPMPC.daqp_data", "QPMPC.theta", "QPMPC.reset", "QPMPC._solve_backend")
"""The controller's set-up, accessors, reset and backend solve (``qp-mpc-rest-setup``)."""
_QP_REST_OTHER = (*_QP_REST_SETTINGS, *_QP_REST_SETUP)
"""The rest of ``qp-mpc-rest``: the settings classes, the solution, the solver set-up."""
_QP_REST_FUNCTIONS = (*_QP_REST_NUMERIC, *_QP_REST_OTHER)
"""Every function of qp_mpc.py in neither ``qp-mpc-solve`` nor ``qp-mpc-build``."""
_FULLCAR_MPC_QP = ("MPCRideWeights.__post_init__", "MPCRideWeights.damping_vector",
                   "ForceLag.__post_init__", "mpc_model", "build_qp_mpc", "design_model_modes",
                   "_state_gain", "QPMPCForceLaw.__init__", "QPMPCForceLaw.reset",
                   "QPMPCForceLaw.evaluation_times", "QPMPCForceLaw._road_preview",
                   "QPMPCForceLaw.step")
"""The part of ``fullcar-mpc`` that decides the figures (``fullcar-mpc-qp``)."""
_QP_REST_TESTS = ("tests/solvers/test_qp_mpc.py", "tests/solvers/test_qp_mpc_contract.py",
                  "tests/solvers/test_qp_mpc_fallback.py",
                  "tests/solvers/test_qp_mpc_step_contract.py",
                  "tests/solvers/test_qp_mpc_rest_contract.py")
"""The fast files of ``qp-mpc-rest`` (test_cvx.py, 21 s, and test_qp_mpc_build_contract.py,
which imports it, are left out: each adds its run time to every surviving mutant)."""

_QP_RUNTIME_TESTS = (
    "tests/design/test_qp_runtime.py::test_c_route_equals_the_python_route_on_stored_states",
    "tests/design/test_qp_runtime.py::"
    "test_c_route_takes_the_same_fallbacks_preview_and_rate_limit",
    "tests/design/test_qp_runtime.py::test_qp_of_the_last_step_is_the_same_on_both_routes")
"""The step through the compiled DAQP runtime against the Python route (needs gcc; each C
step is compiled once into ``EHAS_CACHE_DIR`` and attached from there for every mutant)."""

_LYAP_REST_NUMERIC = ("_law_parts", "error_dynamics", "hurwitz_check", "_box", "_q_matrices",
                      "_low_offset", "lyapunov_bound", "Trajectory.road_samples",
                      "_HeldInput.at", "sampled_data_analysis", "sampled_data_check",
                      "closed_loop_matrix", "lyapunov_matrix_at", "polytope_vertices")
"""The numeric half of ``lyapunov-rest`` (``lyapunov-rest-numeric``)."""
_LYAP_REST_SYMBOLIC = ("_plant_function", "_symbolic_pieces", "_evaluate", "estimate_residual",
                       "law_block", "simulate_closed_loop", "_linear_pieces")
"""The symbolic half of ``lyapunov-rest`` (``lyapunov-rest-symbolic``)."""
_LYAP_REST_TESTS = ("tests/design/test_lyapunov.py", "tests/design/test_check_anchors.py",
                    "tests/design/test_lmi_row_contract.py",
                    "tests/design/test_lyapunov_check_contract.py",
                    "tests/design/test_lyapunov_rest_contract.py")
"""The fast files of the numeric half (8–16 s together)."""
_LYAP_REST_SYMBOLIC_TESTS = (*_LYAP_REST_TESTS, "tests/design/test_trajectory_margin.py",
                             "tests/design/test_lyapunov_symbolic_contract.py")
"""The symbolic half's: the numeric half's, the trajectory margin's closed forms (3 s, runs
and residual samples of scalar loops) and the symbolic half's own contract file."""

_BASELINE_TESTS = tuple(f"tests/design/test_baselines.py::{t}" for t in (
    "test_passive_law_is_zero_and_has_no_state",
    "test_skyhook_uses_the_absolute_corner_velocity", "test_critical_skyhook_gain_of_the_seed",
    "test_skyhook_on_the_eh_plant_is_a_cascade",
    "test_performance_weights_are_the_quadratic_form_of_the_outputs",
    "test_continuous_lqr_solves_the_riccati_equation_and_its_cost_is_lyapunov",
    "test_lqr_on_casadi_matrices_equals_lqr_on_hand_built_matrices",
    "test_discrete_lqr_tends_to_the_continuous_gain", "test_lqr_law_is_minus_k_x",
    "test_stationary_rms_equals_the_frequency_domain_integral",
    "test_bad_inputs_raise_typed_errors",
    "test_casadi_law_of_lqr_through_for_plant_matches_gain"))
"""test_baselines.py without its two long simulations (13-15 s each under load)."""

MODULES: dict[str, Target] = {
    "metrics": Target("ehas/metrics.py", ("tests/ehas/test_metrics.py",
                                          "tests/ehas/test_metrics_contract.py")),
    "lyapunov-checks": Target(
        "ehas/design/lyapunov.py",
        ("tests/design/test_lyapunov.py", "tests/design/test_check_anchors.py",
         "tests/design/test_lmi_row_contract.py", "tests/design/test_lyapunov_check_contract.py"),
        ("trajectory_check", "lyapunov_values", "lyapunov_check", "robust_lmi_margin",
         "robust_lmi_check")),
    # the rest of lyapunov.py: the error dynamics and Hurwitz row, the residual estimate and
    # the Lyapunov constants, the closed-loop run, the sampled-data row, the linearised loop,
    # P(σ) and the polytope's vertices (_HeldInput.duration is a property: not mutated), in
    # two halves: the numeric one and the symbolic one (the CasADi pieces of the residual, its
    # sample, the law's block, the run, the linearised loop)
    "lyapunov-rest": Target("ehas/design/lyapunov.py", _LYAP_REST_SYMBOLIC_TESTS,
                            (*_LYAP_REST_NUMERIC, *_LYAP_REST_SYMBOLIC)),
    "lyapunov-rest-numeric": Target("ehas/design/lyapunov.py", _LYAP_REST_TESTS,
                                    _LYAP_REST_NUMERIC),
    "lyapunov-rest-symbolic": Target("ehas/design/lyapunov.py", _LYAP_REST_SYMBOLIC_TESTS,
                                     _LYAP_REST_SYMBOLIC),
    "rmpc-gains": Target(
        "ehas/design/rmpc.py", ("tests/design/test_rmpc.py", "tests/design/test_rmpc_contract.py"),
        ("_pi_exact", "_pi", "cost_matrix", "_solve_fraction", "chen_gains_exact",
         "chen_gains", "companion_matrix", "error_dynamics_roots")),
    # the rest of rmpc.py: the law's derivation, its weights, limits and Hessian check, the
    # symbolic LDL solve, saturation and the RMPCLaw methods (reference_offsets is a
    # property, which mutmut does not mutate)
    "rmpc-law": Target(
        "ehas/design/rmpc.py",
        ("tests/design/test_rmpc.py", "tests/design/test_rmpc_contract.py",
         "tests/design/test_rmpc_law_contract.py"),
        ("DerivationSettings.__post_init__", "RMPCLaw.block", "RMPCLaw._vector",
         "RMPCLaw.evaluate", "_weight", "_limits", "saturate", "_ldl_solve", "_opts",
         "_check_hessian", "derive_rmpc", "law_with_limits")),
    # the check runner's decision and output functions (the rows of a derived design are
    # computed by lyapunov/lie/rmpc, measured there; _lyapunov_checks, _lmi_check and the
    # runs need a derivation and closed-loop runs per mutant and are left out)
    "checks-runner": Target(
        "ehas/checks.py",
        ("tests/ehas/test_checks_contract.py", "tests/ehas/test_check_rows_fail.py",
         "tests/ehas/test_checks.py::test_car_plant_factors_scale_the_linear_model",
         "tests/ehas/test_checks.py::test_to_json_non_finite_figures_become_strings",
         "tests/ehas/test_checks.py::test_run_checks_rejects_bad_arguments"),
        ("car_plant", "_expected_degree", "_degrees_check", "_decoupling_checks",
         "_hurwitz_check", "_lmi_coordinates", "_box_coordinates", "_runs_skipped",
         "_as_config", "_figure_text", "format_table", "_json_figure", "to_json")),
    # the limits of the constraint rows and of compare's limits_ok / broken_limits
    "limits": Target(
        "ehas/limits.py",
        ("tests/ehas/test_limits_contract.py", "tests/ehas/test_report.py",
         "tests/ehas/test_check_rows_fail.py::test_constraint_rows_fail_one_at_a_time",
         "tests/ehas/test_checks.py::test_constraint_results_against_limits")),
    # compare's headline: the % changes, verdicts, tables and the paper's Table 4
    "compare-headline": Target(
        "ehas/report.py",
        ("tests/ehas/test_compare_headline.py",
         "tests/ehas/test_report.py::test_limits_name_the_broken_ones_against_independent_figures",
         "tests/ehas/test_report.py::test_summary_states_the_verdicts_the_numbers_give",
         "tests/ehas/test_report.py::test_detail_table_marks_the_broken_cell",
         "tests/ehas/test_report.py::test_paper_block_uses_bump_paper_when_present"),
        ("change_or_none", "_fmt", "_change", "is_random_road", "headline_keys",
         "_limit_metric", "_broken", "peak_table", "detail_table", "format_metrics",
         "_reductions", "_verdict_cell", "summary_block", "paper_block")),
    # the fault.* rows of `ehas check`: the rest and decay figures, the row's verdict and
    # text, the runs behind them (the faulted runs themselves are ehas/faults.py's)
    "fault-rows": Target(
        "ehas/checks.py",
        ("tests/ehas/test_fault_rows_contract.py",
         "tests/ehas/test_faults.py::test_rest_and_decay_of_known_signals",
         "tests/ehas/test_faults.py::test_fault_row_passes_and_fails_on_cases_built_for_it",
         "tests/ehas/test_faults.py::"
         "test_fault_rows_of_a_real_controller_fail_a_stuck_spool_and_pass_a_closed_valve"),
        ("_rms", "rest_ratio", "decay_ratio", "_change_text", "fault_check_row",
         "fault_checks")),
    # the check runner's rows that need a derived design or closed-loop runs: the modes of
    # the design loop and of the EH loop, the RK4 row, the Lyapunov rows over the vertices,
    # the LMI row and its interior test, the constraint runs, and run_checks itself (the
    # runs, the LMI solves and the derivation stubbed where a row only decides and words)
    "checks-rows": Target(
        "ehas/checks.py",
        ("tests/ehas/test_check_runner_contract.py", "tests/ehas/test_check_rows_fail.py",
         "tests/ehas/test_checks.py::test_singular_derivation_error_is_reported",
         "tests/ehas/test_checks.py::test_run_checks_rejects_bad_arguments"),
        ("_modes_check", "_eh_modes_check", "_rk4_check", "_lyapunov_checks", "_margin",
         "_vertex_matrices", "_interior_test", "_lmi_check", "_constraint_checks",
         "run_checks")),
    # the rest of the runner: another controller's rows, the design model the rows read,
    # the force loop of the EH rows, the monitor's words, the LMI row alone
    "checks-other": Target(
        "ehas/checks.py",
        ("tests/ehas/test_check_runner_contract.py", "tests/ehas/test_check_rows_fail.py",
         "tests/ehas/test_checks.py::test_singular_derivation_error_is_reported",
         "tests/ehas/test_checks.py::test_run_checks_rejects_bad_arguments"),
        ("_controller_checks", "_force_feedback", "monitor_text", "build_design",
         "DesignModel.nominal", "DesignModel.plant", "robust_margin_check")),
    # the law the Lyapunov, LMI and sampled-data rows analyse when the road is not measured,
    # and the nominal force law of the EH rows
    "checks-blind": Target(
        "ehas/checks.py",
        ("tests/ehas/test_check_runner_contract.py",
         "tests/ehas/test_checks.py::test_road_blind_law_ignores_the_road"),
        ("_blind", "road_blind", "NominalForceLaw.initial_law_state",
         "NominalForceLaw.force_law", "NominalForceLaw.block")),
    # the two codegen rows of `ehas check`: a CasADi law exported, compiled and compared
    # with the law in CasADi's VM; a QP-MPC's DAQP route in C beside its Python route (each
    # mutant exports C; the compile cache of EHAS_CACHE_DIR makes the rebuilds hits).
    # test_checks.py::test_codegen_hook_is_called_and_default_hook_verifies is left out: 18 s,
    # and its run_checks solves the LMI with Clarabel, whose thread pool (started in mutmut's
    # parent by the stats run) deadlocks the forked mutant processes
    "checks-codegen": Target(
        "ehas/checks.py",
        ("tests/ehas/test_codegen_rows_contract.py", "tests/ehas/test_codegen_check.py"),
        ("default_codegen_check", "mpc_codegen_check")),
    # compare's faults section
    "fault-report": Target(
        "ehas/report.py",
        ("tests/ehas/test_fault_rows_contract.py",
         "tests/ehas/test_faults.py::"
         "test_compare_reports_each_fault_against_the_fault_free_run"),
        ("fault_table", "faults_block")),
    "lmi": Target(
        "ehas/solvers/lmi.py",
        ("tests/solvers/test_lmi.py", "tests/solvers/test_lmi_contract.py",
         "tests/design/test_check_anchors.py::"
         "test_common_margin_of_the_oscillator_matches_shorten_narendra",
         "tests/design/test_check_anchors.py::"
         "test_parameter_dependent_margin_of_the_oscillator_reaches_the_stability_limit")),
    # the QP: its rows and bounds, condensing, the reduction of θ, the step's inputs, solve
    # and fallback, the plan's diagnostics (not the argument checks of the dataclasses, the
    # solver set-up, nor discretize_zoh / stage_weights / discrete_lqr, thin calls of
    # solvers/linalg.py)
    "qp-mpc": Target(
        "ehas/solvers/qp_mpc.py", ("tests/solvers/test_qp_mpc.py", "tests/solvers/test_cvx.py",
                                   "tests/solvers/test_qp_mpc_contract.py",
                                   "tests/solvers/test_qp_mpc_fallback.py",
                                   "tests/solvers/test_qp_mpc_step_contract.py",
                                   "tests/solvers/test_qp_mpc_build_contract.py"),
        ("QPMPC._build_sparse", "QPMPC._condense", "QPMPC._reduce", "QPMPC._theta_reduction",
         "QPMPC._parse",
         "QPMPC.qp_matrices", "QPMPC._violations", "QPMPC._rollout", "QPMPC.solve",
         "QPMPC._road", "QPMPC._diagnostics")),
    # the rest of the QP target, in two parts: the step (solve, the road and θ parsing, the
    # plan's diagnostics) and the construction of the sparse and condensed programs
    "qp-mpc-solve": Target(
        "ehas/solvers/qp_mpc.py", ("tests/solvers/test_qp_mpc.py", "tests/solvers/test_cvx.py",
                                   "tests/solvers/test_qp_mpc_contract.py",
                                   "tests/solvers/test_qp_mpc_fallback.py",
                                   "tests/solvers/test_qp_mpc_step_contract.py",
                                   *_QP_RUNTIME_TESTS),
        ("QPMPC.solve", "QPMPC._road", "QPMPC._parse", "QPMPC._diagnostics")),
    "qp-mpc-build": Target(
        "ehas/solvers/qp_mpc.py", ("tests/solvers/test_qp_mpc.py", "tests/solvers/test_cvx.py",
                                   "tests/solvers/test_qp_mpc_contract.py",
                                   "tests/solvers/test_qp_mpc_fallback.py",
                                   "tests/solvers/test_qp_mpc_step_contract.py",
                                   "tests/solvers/test_qp_mpc_build_contract.py"),
        ("QPMPC._build_sparse", "QPMPC._condense")),
    # the rest of qp_mpc.py: the helpers and validators, the settings classes, the solution
    # object, the discretisation, the stage weights and LQR, the controller's construction,
    # reduction, solver set-up, accessors, rollout and violations (properties: not mutated)
    "qp-mpc-rest": Target("ehas/solvers/qp_mpc.py",
                          (*_QP_REST_TESTS, "tests/solvers/test_qp_mpc_settings_contract.py",
                           "tests/solvers/test_qp_mpc_setup_contract.py"),
                          _QP_REST_FUNCTIONS),
    # in two parts: the numeric one with the two fast files (measured first), the others
    "qp-mpc-rest-numeric": Target(
        "ehas/solvers/qp_mpc.py", ("tests/solvers/test_qp_mpc.py",
                                   "tests/solvers/test_qp_mpc_contract.py",
                                   "tests/solvers/test_qp_mpc_rest_contract.py"),
        _QP_REST_NUMERIC),
    "qp-mpc-rest-other": Target("ehas/solvers/qp_mpc.py", _QP_REST_TESTS, _QP_REST_OTHER),
    # the other part in two: the settings classes, OSQP's vector check, MPCSolution and the
    # StepBackend protocol (with their contract file), and the controller's set-up
    "qp-mpc-rest-settings": Target(
        "ehas/solvers/qp_mpc.py",
        (*_QP_REST_TESTS, "tests/solvers/test_qp_mpc_settings_contract.py"), _QP_REST_SETTINGS),
    # the controller's set-up (construction, DAQP and OSQP workspaces, the step's vectors),
    # its accessors (first_move_map, qp_matrices, daqp_data, theta), reset, attach_step and
    # the step through an attached backend
    "qp-mpc-rest-setup": Target(
        "ehas/solvers/qp_mpc.py",
        (*_QP_REST_TESTS, "tests/solvers/test_qp_mpc_setup_contract.py"), _QP_REST_SETUP),
    "lie": Target(
        "ehas/design/lie.py",
        ("tests/design/test_lie.py", "tests/design/test_dynamic_extension.py",
         "tests/design/test_lie_contract.py")),
    # Models, fractional and fuzzy modules (docs/testing/mutation.md).
    "vehicle": Target("ehas/models/vehicle.py", ("tests/models/test_vehicle.py",
                                                  "tests/models/test_vehicle_contract.py")),
    "hydraulics": Target("ehas/models/hydraulics.py",
                         ("tests/models/test_hydraulics.py",
                          "tests/models/test_hydraulics_contract.py")),
    "road": Target(
        "ehas/models/road.py",
        ("tests/models/test_road.py", "tests/models/test_road_contract.py"),
        ("_time_grid", "iso8608_class_bounds", "iso8608_psd", "road_psd", "ou_coefficients",
         "_ou_track", "RoadProfile.at", "RoadProfile.rate", "Iso8608Road.generate",
         "_triangle", "BumpTest.generate", "load_road_csv")),
    "fopid": Target(
        "ehas/design/fopid.py",
        ("tests/design/test_fopid.py", "tests/design/test_fopid_contract.py"),
        ("gl_weights", "_scale_by_step", "gl_derivative", "GLDifferintegrator.step",
         "_standard_fractional", "_with_integer_part", "_tidy", "oustaloup",
         "_quadratic_roots", "oustaloup_refined", "zpk_freqresp", "sos_freqresp",
         "discretize_zpk", "FOPID.__init__", "FOPID._operator", "FOPID._kernel",
         "FOPID.continuous_freqresp", "FOPID.approx_freqresp", "FOPID.discrete_freqresp")),
    # the rest of fopid.py: the argument checks, the FOPID's runtime (the section cascade,
    # step, casadi_step, block, state and reset), the PID and the GL stepper's set-up
    # (properties such as FOPIDSettings.warp are not mutated by mutmut: its trampoline needs
    # a plain function)
    "fopid-runtime": Target(
        "ehas/design/fopid.py",
        ("tests/design/test_fopid.py", "tests/design/test_fopid_contract.py",
         "tests/design/test_fopid_runtime_contract.py"),
        ("_check_band", "_check_alpha", "GLDifferintegrator.__init__",
         "GLDifferintegrator.reset", "FOPIDGains.__post_init__", "FOPIDSettings.__post_init__",
         "_FloatOps.where", "_FloatOps.logical_and", "_FloatOps.logical_or", "_CasadiOps.where",
         "FOPID.initial_state", "FOPID.reset", "FOPID.integral_zpk", "FOPID.derivative_zpk",
         "FOPID._cascade", "FOPID.step", "FOPID.casadi_step", "FOPID.block", "PID.__init__")),
    # the rest of road.py: the validation of the settings and the profile, the shorthand
    # generators, the CSV writer and parser (RoadProfile.duration is a property: not mutated)
    "road-input": Target(
        "ehas/models/road.py",
        ("tests/models/test_road.py", "tests/models/test_road_contract.py",
         "tests/models/test_road_input_contract.py"),
        ("_seed", "_road_class", "RoadProfile.__post_init__", "RoadProfile._check_t",
         "RoadProfile.save_csv", "Iso8608Road.__post_init__", "iso8608_road",
         "BumpTest.__post_init__", "bump_road", "paper_bump_road", "_read_csv")),
    "fuzzy": Target(
        "ehas/design/fuzzy.py", ("tests/design/test_fuzzy.py",
                                 "tests/design/test_fuzzy_contract.py"),
        ("fls_basis", "FuzzySettings.centres", "FuzzySettings.widths",
         "FuzzyApproximator.rule_centres", "FuzzyApproximator.basis_values",
         "FuzzyApproximator.evaluate", "FuzzyApproximator.fit_least_squares",
         "radial_projection", "weight_rate", "weight_update", "robust_term", "alpha_rate",
         "alpha_update", "lyapunov_matrix", "build_robust_law")),
    # the rest of fuzzy.py: the settings' and the inputs' checks, the approximator's set-up,
    # symbolic basis and sample region, the composite law's block and state split, the Q0
    # list (test_fit_error_decreases_as_sets_grow, 6-9 s, left out: it makes every surviving
    # mutant of the settings slow and covers only the fit)
    "fuzzy-rest": Target(
        "ehas/design/fuzzy.py",
        (*(f"tests/design/test_fuzzy.py::{t}" for t in (
            "test_kappa_solves_fixed_point", "test_tanh_inequality_on_dense_grid",
            "test_basis_partition_of_unity_everywhere",
            "test_basis_far_outside_is_one_hot_at_nearest_corner",
            "test_basis_matches_numpy_twin", "test_basis_peaks_at_rule_centre",
            "test_width_rule_crossing_half", "test_fit_of_constant_is_exact",
            "test_projection_keeps_weights_in_ball_long_random_run",
            "test_radial_projection_is_nonexpansive_towards_ideal_weights",
            "test_radial_projection_is_differentiable_at_rest",
            "test_discrete_projection_is_first_order_continuous_operator",
            "test_sigma_modification_bounds_weights",
            "test_alpha_update_matches_formula_and_stays_in_bounds",
            "test_lyapunov_matrix_against_hand_solution", "test_step_without_terms_equals_nominal",
            "test_step_matches_independent_computation", "test_saturation_applies_to_the_sum",
            "test_composite_reduces_tracking_error_under_plant_disturbance",
            "test_composite_does_not_degrade_without_disturbance",
            "test_composite_on_derived_rmpc_law", "test_step_exports_to_c_and_matches",
            "test_settings_validation", "test_build_validation")),
         "tests/design/test_fuzzy_contract.py", "tests/design/test_fuzzy_rest_contract.py"),
        ("FuzzySettings.__post_init__", "_per_input", "FuzzyApproximator.__init__",
         "FuzzyApproximator.basis", "FuzzyApproximator._samples",
         "FuzzyApproximator.sample_region", "RobustRMPCLaw.block", "RobustRMPCLaw.split_state",
         "_q0_list")),
    # the full-car QP-MPC (design/fullcar/mpc.py): every function (the properties are not
    # mutated); test_qp_runtime.py and test_codegen_daqp.py are left out (they compile the
    # exported C of the QP, again for every mutant that changes its data)
    "fullcar-mpc": Target(
        "ehas/design/fullcar/mpc.py",
        ("tests/design/test_fullcar_mpc.py", "tests/design/test_fullcar_mpc_lqr.py",
         "tests/ehas/test_faults.py::test_qp_fail_window_counts_one_fallback_per_failed_solve",
         "tests/design/test_fullcar_mpc_contract.py"),
        (*_FULLCAR_MPC_QP, "_demand_player", "identify_force_lag", "compiled_force_loop",
         "QPMPCController.__init__", "QPMPCController.reset", "QPMPCController.step",
         "QPMPCController.evaluation_times", "QPMPCController.inject_failures",
         "QPMPCController.run_meta", "_unconstrained_law_block", "closed_loop_modes")),
    # the part of fullcar-mpc that decides the figures, measured first: weights, force lag,
    # prediction model and limits, the QP's construction, the design-model modes, the MPC
    # block (what it feeds the QP: state, force state, preview; the hold, the failures)
    "fullcar-mpc-qp": Target(
        "ehas/design/fullcar/mpc.py",
        ("tests/design/test_fullcar_mpc.py", "tests/design/test_fullcar_mpc_lqr.py",
         "tests/ehas/test_faults.py::test_qp_fail_window_counts_one_fallback_per_failed_solve",
         "tests/design/test_fullcar_mpc_contract.py"),
        _FULLCAR_MPC_QP),
    # its second part: the controller's run-time methods and the compiled force loop
    "fullcar-mpc-controller": Target(
        "ehas/design/fullcar/mpc.py",
        ("tests/design/test_fullcar_mpc.py", "tests/design/test_fullcar_mpc_lqr.py",
         "tests/ehas/test_faults.py::test_qp_fail_window_counts_one_fallback_per_failed_solve",
         "tests/design/test_fullcar_mpc_contract.py"),
        ("compiled_force_loop", "QPMPCController.reset", "QPMPCController.step",
         "QPMPCController.evaluation_times", "QPMPCController.inject_failures",
         "QPMPCController.run_meta")),
    # the full-car baselines of `ehas compare` (passive, skyhook, LQR, the stationary RMS;
    # the abstract _StaticForceLaw._force is left out) and the EH force loop every EH row
    # runs through (test_baselines.py's two long simulations, 13-15 s each, test_fopid_loop.py,
    # 12-40 s per loop test, and the simulations of test_plant.py and test_integrate.py, which
    # compile a new native loop for every mutant, left out)
    "fullcar-baselines": Target(
        "ehas/design/fullcar/baselines.py",
        (*_BASELINE_TESTS, "tests/design/test_fullcar_baselines_contract.py"),
        ("_StaticForceLaw.initial_law_state", "_StaticForceLaw.force_law",
         "_StaticForceLaw.block", "Passive._force", "critical_skyhook", "Skyhook.__init__",
         "Skyhook._force", "RideWeights.__post_init__", "RideWeights.vector",
         "performance_weights", "lqr_gain", "discrete_lqr_gain", "LQR.__init__",
         "LQR._force", "LQR.closed_loop", "stationary_rms")),
    "fullcar-force-loop": Target(
        "ehas/design/fullcar/force_loop.py",
        ("tests/design/test_baselines.py::test_skyhook_on_the_eh_plant_is_a_cascade",
         "tests/design/test_baselines.py::test_casadi_law_of_lqr_through_for_plant_matches_gain",
         "tests/design/test_fullcar_force_loop_contract.py"),
        ("force_law_block", "force_block", "force_law_function",
         "PIForceLoopSettings.__post_init__", "PIForceLoop.__init__",
         "PIForceLoop.initial_state", "PIForceLoop.casadi_step", "ValveServo.__post_init__",
         "ValveServo.command", "_cname", "body_state_block", "feedback_block",
         "force_loop_block", "for_plant")),
    # the mode analysis behind the modes.* rows of `ehas check` and the linearised loop (the
    # properties of ModeReport, worst_damping, worst_mode, stable and all_damped, are not
    # mutated by mutmut; the contract file reads them)
    "modes": Target(
        "ehas/solvers/modes.py",
        ("tests/ehas/test_analysis.py",
         "tests/test_quarter_car_end_to_end.py::"
         "test_rmpc_law_and_modes_against_the_hand_derived_closed_loop",
         "tests/ehas/test_check_runner_contract.py::test_design_loop_modes_figure_by_scipy_zoh",
         "tests/solvers/test_modes_contract.py"),
        ("damping", "map_to_continuous", "ModeReport.from_matrices", "ModeReport.poorly_damped",
         "ModeReport.table", "_operating_point", "sampled_loop_matrix", "linear_loop",
         "zoh_loop_matrix", "loop_modes")),
    # the linear algebra behind ZOH, LQR and the Lyapunov solves
    "linalg": Target(
        "ehas/solvers/linalg.py",
        ("tests/solvers/test_linalg.py", "tests/solvers/test_linalg_contract.py"),
        ("_square", "_rows", "zoh", "van_loan", "_arrays", "_riccati", "lqr", "dlqr",
         "continuous_lyapunov", "discrete_lyapunov")),
    # the cvxpy twin of the QP-MPC and the normalised common-Lyapunov LMI (test_cvx.py takes
    # 11-21 s; test_qp_mpc_build_contract.py, test_fullcar_mpc.py and test_codegen_daqp.py,
    # which also build a CvxMPC, are slower and left out)
    "cvx": Target(
        "ehas/solvers/cvx.py",
        ("tests/solvers/test_cvx.py", "tests/solvers/test_cvx_contract.py"),
        ("_psd_factor", "CvxMPC.__init__", "CvxMPC.reset", "CvxMPC.solve",
         "common_lyapunov_lmi")),
}
"""The modules this script knows, by name."""

DEFAULT_RUN = ("checks-runner", "checks-rows", "checks-other", "checks-blind", "limits",
               "compare-headline", "lmi", "qp-mpc", "lie", "metrics", "rmpc-gains",
               "rmpc-law", "lyapunov-checks", "lyapunov-rest", "fopid-runtime",
               "road-input", "fuzzy-rest", "qp-mpc-rest", "checks-codegen",
               "fullcar-baselines", "fullcar-force-loop", "fullcar-mpc", "modes", "linalg",
               "cvx")
"""What ``make mutation`` runs."""


TIMEOUT_MULTIPLIER = 5.0
"""mutmut's ``timeout_multiplier``: a mutant whose tests take longer than this many times
their clean duration is a timeout (counted as killed).  On a machine loaded by other jobs a
clean test can take several times its quiet duration; raise it there (``--timeout-multiplier``)
so that slow runs are not counted as kills."""


def _test_file(test: str) -> str:
    """The file of a test given as a file or a pytest node id."""
    return test.split("::", 1)[0]


def mutant_prefix(module: str, function: str) -> str:
    """mutmut's name prefix of the mutants of ``function`` (``Class.method`` for a method)
    in ``module`` (dotted)."""
    if "." in function:
        cls, meth = function.split(".", 1)
        return f"{module}.xǁ{cls}ǁ{meth}__mutmut_"
    return f"{module}.x_{function}__mutmut_"


def _skip_unselected(path: Path, functions: tuple[str, ...]) -> int:
    """Mark every function and method of ``path`` outside ``functions`` with mutmut's
    ``# pragma: no mutate block`` (on the line of its colon), so that mutmut neither
    generates nor runs their mutants; returns how many were marked.  The file is a
    throw-away copy: a comment already on that line is replaced, nothing else changes (the
    line numbers stay those of the repository's file).  A name of ``functions`` that the
    file does not define is a ValueError."""
    import libcst as cst  # mutmut's own dependency: present wherever mutmut runs

    wanted = set(functions)

    class Mark(cst.CSTTransformer):
        def __init__(self) -> None:
            self.stack: list[str] = []
            self.depth = 0
            self.marked = 0
            self.seen: set[str] = set()

        def visit_ClassDef(self, node: cst.ClassDef) -> bool:
            self.stack.append(node.name.value)
            return True

        def leave_ClassDef(self, original: cst.ClassDef, updated: cst.ClassDef) -> cst.ClassDef:
            self.stack.pop()
            return updated

        def visit_FunctionDef(self, node: cst.FunctionDef) -> bool:
            self.depth += 1
            return True

        def leave_FunctionDef(self, original: cst.FunctionDef,
                              updated: cst.FunctionDef) -> cst.FunctionDef:
            self.depth -= 1
            if self.depth > 0 or len(self.stack) > 1:  # nested: part of its outer function
                return updated
            name = ".".join([*self.stack, updated.name.value])
            self.seen.add(name)
            if name in wanted or not isinstance(updated.body, cst.IndentedBlock):
                return updated
            self.marked += 1
            header = updated.body.header.with_changes(
                whitespace=cst.SimpleWhitespace("  "),
                comment=cst.Comment("# pragma: no mutate block"))
            return updated.with_changes(body=updated.body.with_changes(header=header))

    mark = Mark()
    tree = cst.parse_module(path.read_text())
    code = tree.visit(mark).code
    missing = sorted(wanted - mark.seen)
    if missing:  # a renamed or moved function would silently leave the selection
        raise ValueError(f"{path.name}: no function or method {missing} to mutate")
    path.write_text(code)
    return mark.marked


def _copy_tests(target: Target, where: Path, exclude: tuple[str, ...] = ()) -> None:
    tests = where / "tests"
    if (tests / "data").exists():
        shutil.rmtree(tests / "data")
    shutil.copytree(ROOT / "tests" / "data", tests / "data")
    for helper in ROOT.glob("tests/**/*.py"):  # conftest files and shared helpers
        if helper.name == "conftest.py" or not helper.name.startswith("test_"):
            dest = where / helper.relative_to(ROOT)
            dest.parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(helper, dest)
    for f in dict.fromkeys(_test_file(t) for t in target.tests):
        dest = where / f
        if f in exclude:
            dest.unlink(missing_ok=True)
            continue
        dest.parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(ROOT / f, dest)
        data = (ROOT / f).parent / "data"  # a test folder's own data (tests/design/data)
        if data.is_dir() and data != ROOT / "tests" / "data":
            shutil.copytree(data, dest.parent / "data", dirs_exist_ok=True)


def _assemble(target: Target, where: Path, exclude: tuple[str, ...] = (),
              timeout_multiplier: float = TIMEOUT_MULTIPLIER) -> None:
    if where.exists():
        shutil.rmtree(where)
    for dest, src in PACKAGE_DIRS.items():
        shutil.copytree(ROOT / src, where / dest, dirs_exist_ok=True,
                        ignore=shutil.ignore_patterns("__pycache__", "*.pyc"))
    if target.functions:
        _skip_unselected(where / target.source, target.functions)
    _copy_tests(target, where, exclude)
    _write_config(target, where, exclude, timeout_multiplier)


def _write_config(target: Target, where: Path, exclude: tuple[str, ...],
                  timeout_multiplier: float = TIMEOUT_MULTIPLIER) -> None:
    tests_list = ", ".join(json.dumps(t) for t in target.tests
                           if _test_file(t) not in exclude)
    text = ("[tool.mutmut]\n"
            'source_paths = ["ehas"]\n'
            f"only_mutate = [{json.dumps(target.source)}]\n"
            f"pytest_add_cli_args_test_selection = [{tests_list}]\n"
            'pytest_add_cli_args = ["-q", "-p", "no:cacheprovider", "-m", "not slow"]\n'
            f"timeout_multiplier = {float(timeout_multiplier)!r}\n"
            "use_git_change_detection = false\n\n"
            "[tool.pytest.ini_options]\n"
            'markers = ["slow: long-running cases"]\n')
    (where / "pyproject.toml").write_text(text)
    if (where / "mutants").exists():
        (where / "mutants" / "pyproject.toml").write_text(text)


def _results(where: Path) -> dict[str, str]:
    out = subprocess.run([sys.executable, "-m", "mutmut", "results", "--all", "true"],
                         cwd=where, capture_output=True, text=True, check=False)
    status: dict[str, str] = {}
    for line in out.stdout.splitlines():
        if ":" in line:
            name, _, st = line.strip().rpartition(":")
            status[name.strip()] = st.strip()
    return status


def run_module(name: str, work: Path, max_children: int, *, exclude: tuple[str, ...] = (),
               mutants: tuple[str, ...] = (), reuse: bool = False,
               earlier: dict | None = None,
               timeout_multiplier: float = TIMEOUT_MULTIPLIER) -> dict:
    """Assemble, run mutmut and summarise one module (see the module docstring).

    ``exclude``: test files of the target left out (a baseline before new tests);
    ``mutants``: run only these mutants (names or patterns, e.g. the survivors of an earlier
    run); ``reuse``: keep the tree and the mutants of an earlier run, refresh only the test
    files; ``earlier``: the summary of the run whose survivors ``mutants`` are: the counts
    written are its counts with the verdicts of the re-run mutants replaced (tests were
    only added, so a mutant killed then is killed now; mutmut itself forgets the verdicts
    when the test selection changes); ``timeout_multiplier``: see
    :data:`TIMEOUT_MULTIPLIER`."""
    target = MODULES[name]
    where = work / name
    if reuse and (where / "mutants").exists():
        _copy_tests(target, where, exclude)
        _write_config(target, where, exclude, timeout_multiplier)
        for f in dict.fromkeys(_test_file(t) for t in target.tests):  # mutmut's copy
            if f not in exclude:
                (where / "mutants" / f).parent.mkdir(parents=True, exist_ok=True)
                shutil.copy2(where / f, where / "mutants" / f)
                if (where / f).parent.joinpath("data").is_dir():
                    shutil.copytree((where / f).parent / "data",
                                    (where / "mutants" / f).parent / "data",
                                    dirs_exist_ok=True)
    else:
        _assemble(target, where, exclude, timeout_multiplier)
    module = target.source[:-3].replace("/", ".")
    prefixes = [mutant_prefix(module, f) for f in target.functions]
    patterns = list(mutants) or [f"{p}*" for p in prefixes]
    env = {**os.environ, "MPLBACKEND": "Agg", "EHAS_NO_PLOTS": "1"}
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-m", "mutmut", "run", "--max-children",
                    str(max_children), *patterns], cwd=where, env=env, check=False)
    elapsed = time.perf_counter() - t0
    status = {k: v for k, v in _results(where).items()
              if not prefixes or k.startswith(tuple(prefixes))}
    if earlier is not None:
        rerun = {k: v for k, v in status.items() if k in set(mutants)}
        kept = {k: v for k, v in earlier.get("status", {}).items() if k not in rerun}
        if not kept:  # a summary without verdicts per mutant: its counts less the re-run
            kept_counts = dict(earlier["counts"])
            for k in mutants:
                was = "no tests" if k in earlier.get("no_tests", ()) else "survived"
                kept_counts[was] = kept_counts.get(was, 0) - 1
        status = {**kept, **rerun}
    counts: dict[str, int] = {}
    for st in status.values():
        counts[st] = counts.get(st, 0) + 1
    if earlier is not None and not kept:
        for st, c in kept_counts.items():
            counts[st] = counts.get(st, 0) + c
        counts = {k: v for k, v in counts.items() if v}
    summary = {"module": name, "source": target.source,
               "tests": [t for t in target.tests if _test_file(t) not in exclude],
               "functions": list(target.functions), "counts": counts,
               "rerun": list(mutants), "status": status,
               "survived": sorted(k for k, v in status.items() if v == "survived"),
               "timeout": sorted(k for k, v in status.items() if v == "timeout"),
               "no_tests": sorted(k for k, v in status.items() if v == "no tests"),
               "seconds": round(elapsed, 1), "loadavg": os.getloadavg()}
    (work / f"{name}.json").write_text(json.dumps(summary, indent=2))
    print(json.dumps({k: summary[k] for k in ("module", "counts", "seconds")}))
    return summary


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("modules", nargs="*", help=f"names of MODULES (default {DEFAULT_RUN})")
    ap.add_argument("--work", type=Path, default=Path("/tmp/ehas-mutation"))
    ap.add_argument("--max-children", type=int, default=2)
    ap.add_argument("--timeout-multiplier", type=float, default=TIMEOUT_MULTIPLIER,
                    help="mutmut's timeout_multiplier (raise it on a loaded machine)")
    ap.add_argument("--list", action="store_true", help="print the known modules and exit")
    ap.add_argument("--exclude-tests", nargs="*", default=[], metavar="FILE",
                    help="test files of the targets to leave out (a baseline)")
    ap.add_argument("--survivors-of", type=Path, metavar="JSON",
                    help="run only the survivors (and mutants without tests) listed in this "
                         "summary of an earlier run (one module)")
    ap.add_argument("--reuse", action="store_true",
                    help="keep the tree and mutants of the earlier run; refresh the tests")
    args = ap.parse_args(argv)
    if args.list:
        for k, t in MODULES.items():
            print(f"{k}: {t.source} <- {', '.join(t.tests)}")
        return 0
    swallowed = [f for f in args.exclude_tests if f in MODULES]
    if swallowed:  # `--exclude-tests FILE limits` reads `limits` as a file to leave out
        print(f"--exclude-tests takes test files, got the module name(s) {swallowed}; put "
              "-- before the module names: --exclude-tests FILE -- MODULE", file=sys.stderr)
        return 2
    names = args.modules or list(DEFAULT_RUN)
    unknown = [n for n in names if n not in MODULES]
    if unknown:
        print(f"unknown module(s) {unknown}; allowed: {sorted(MODULES)}", file=sys.stderr)
        return 2
    mutants: tuple[str, ...] = ()
    earlier = None
    if args.survivors_of is not None:
        if len(names) != 1:
            print("--survivors-of needs exactly one module", file=sys.stderr)
            return 2
        earlier = json.loads(args.survivors_of.read_text())
        mutants = tuple(earlier["survived"]) + tuple(earlier.get("no_tests", ()))
        if not mutants:
            print(f"{args.survivors_of}: no survivors to run", file=sys.stderr)
            return 0
    args.work.mkdir(parents=True, exist_ok=True)
    for n in names:
        run_module(n, args.work, args.max_children, exclude=tuple(args.exclude_tests),
                   mutants=mutants, reuse=args.reuse, earlier=earlier,
                   timeout_multiplier=args.timeout_multiplier)
    return 0


if __name__ == "__main__":
    sys.exit(main())
