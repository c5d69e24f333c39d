"""Session set-up shared by every test.

**The packing cache.**  The tests never read or write the user's packing cache
(``~/.cache/granflow``, which the user's runs use): for the whole session ``$GRANFLOW_CACHE``
points to ``granflow-cache`` under pytest's temporary directory, set in ``os.environ`` so
that the subprocesses the tests start (``granflow run``, Dask workers, spawned pool workers)
use it too.  It starts empty, as on CI, and each packing is prepared once per session (also
under pytest-xdist, whose workers share it).  (Set
``GRANFLOW_TEST_CACHE=DIR`` to keep the tests' packings in DIR between sessions; the cache keys
hash the preparation and engine sources, so a kept packing is the one a fresh session would
prepare.  DIR may not be the user's cache.)

**The unit tier.**  ``make test-fast`` (``pytest -m "not slow"``) leaves out the tests marked
``slow`` here (:func:`pytest_collection_modifyitems`): those that run DEM of noticeable cost
(engine runs of prepared packings, ``granflow run``s, their subprocesses), LAMMPS, or a fresh
virtual environment.  ``make test`` runs every test.

**Shared runs.**  :func:`tiny_shear_point` is one tiny planar-shear point, run once per
session (per xdist worker), for the modules that need that very point unobserved.

**External programs.**  The ``lmp`` fixture is LAMMPS's executable: a test that takes it is
skipped, with the reason, where LAMMPS is not installed, and fails there under
``GRANFLOW_REQUIRE_LAMMPS=1`` (CI: ``.ci/run`` installs LAMMPS and sets it).
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from _requirements import lammps_executable

#: the user's cache, which the tests must not use
USER_CACHE = Path.home() / ".cache" / "granflow"


def _session_cache(tmp_path_factory) -> Path:
    keep = os.environ.get("GRANFLOW_TEST_CACHE")
    if keep:
        d = Path(keep).expanduser().resolve()
        user = {USER_CACHE.resolve()}
        if os.environ.get("GRANFLOW_CACHE"):
            user.add(Path(os.environ["GRANFLOW_CACHE"]).expanduser().resolve())
        if d in user:
            raise pytest.UsageError(f"GRANFLOW_TEST_CACHE={keep} is the user's packing cache; "
                                    f"give the tests a directory of their own")
        d.mkdir(parents=True, exist_ok=True)
        return d
    if os.environ.get("PYTEST_XDIST_WORKER"):
        # pytest-xdist (`make test` runs two workers): one cache for all workers, under the
        # session's shared temporary directory; a packing two workers need at once is
        # prepared by one of them under the cache's file lock, the other waits and loads it
        d = tmp_path_factory.getbasetemp().parent / "granflow-cache"
        d.mkdir(exist_ok=True)
        return d
    return tmp_path_factory.mktemp("granflow-cache", numbered=False)


#: modules whose tests (nearly) all run DEM of noticeable cost: `granflow run`s of tiny or quick
#: profiles (in-process or as subprocesses), interrupted and resumed points, worker processes
SLOW_MODULES = {
    "test_runner_dem", "test_resume", "test_stop", "test_run_folder", "test_size_effect",
    "test_size_effect_chute", "test_scenes_channel", "test_stress", "test_adaptive", "test_chute_packings", "test_bench",
    "test_sigterm_resume", "test_digests", "test_concurrent_runs",
}

#: the tests of the other modules that do (their measured cost under load, one process, was
#: 8 s or more: engine runs of prepared packings or thousands of steps, `granflow run`s, Dask
#: clusters, killed workers, the NGF threshold sweeps over five decades of size);
#: {module: {test function}} -- every parametrisation of a name
SLOW_TESTS = {
    "test_advice": {"test_a_run_prints_no_engine_warning"},
    "test_api": {"test_docs_api_example_runs"},
    "test_cli": {"test_a_backend_the_machine_lacks_is_named_before_anything_runs",
                 "test_plot_writes_fig5_png", "test_run_annular_quick_writes_results",
                 "test_threshold_json_matches_api_and_methods_agree"},
    "test_cli_paths": {"test_json_output_is_one_document_on_stdout"},
    "test_cli_run": {"test_set_changes_the_resolved_spec_and_is_recorded",
                     "test_quiet_prints_only_the_end_table"},
    "test_dem_contacts": {"test_no_contact_missed_at_neighbour_list_rebuilds",
                          "test_restitution_within_1_percent_for_every_pair",
                          "test_spinning_disk_slides_at_coulomb_limit_then_rolls"},
    "test_dem_engine": {"test_acquire_reuses_the_compiled_engine_and_stays_bitwise_exact",
                        "test_bitwise_identical_with_one_and_two_threads",
                        "test_checkpoint_restore_continues_bitwise",
                        "test_energy_conserved_over_many_collisions_at_second_order",
                        "test_energy_conserved_with_tangential_springs",
                        "test_history_continuous_across_periodic_wrap",
                        "test_kernels_contain_only_the_effects_called_for",
                        "test_momentum_conserved_to_round_off_in_periodic_box",
                        "test_stable_dense_vibrated_and_sheared"},
    "test_dem_load_walls": {"test_impulse_balance_of_a_sheared_lid",
                            "test_load_drive_needs_a_moving_wall_and_a_positive_inertia",
                            "test_load_driven_lid_restarts_bitwise",
                            "test_reused_engine_repeats_a_gravity_run_bitwise",
                            "test_untouched_ring_spins_up_under_a_torque",
                            "test_untouched_wall_accelerates_uniformly"},
    "test_dem_parallel": {"test_bitwise_identical_with_one_and_two_threads",
                          "test_contact_duration_is_damped_oscillator_half_period",
                          "test_disk_on_incline_sticks_below_and_slides_above_threshold",
                          "test_gpu_form_follows_the_serial_trajectory_and_restarts_bitwise",
                          "test_history_continuous_across_periodic_wrap",
                          "test_impulse_balance_of_a_sheared_lid",
                          "test_lid_sticks_below_and_slides_above_the_yield_stress",
                          "test_lost_grain_and_absurd_overlap_raise",
                          "test_overfull_cell_stops_with_a_clear_error",
                          "test_parallel_loop_follows_the_serial_trajectory",
                          "test_radial_servo_ring_moves_toward_target_pressure",
                          "test_restart_continues_bitwise_and_needs_no_list",
                          "test_restitution_within_1_percent_for_every_pair",
                          "test_rotating_ring_grains_stay_on_circle_and_co_rotate",
                          "test_servo_lid_reaches_target_pressure",
                          "test_sheared_packing_respects_coulomb_and_matches_numpy_contact_law",
                          "test_untouched_ring_spins_up_under_a_torque"},
    "test_dem_walls": {"test_packing_settles_at_rest_under_gravity_on_rough_floor",
                       "test_radial_servo_ring_moves_toward_target_pressure",
                       "test_rotating_ring_grains_stay_on_circle_and_co_rotate"},
    "test_executors": {"test_ctrl_c_to_the_process_group_leaves_no_processes",
                       "test_dask_cluster_worker_killed_mid_task_resumes_from_checkpoint",
                       "test_interrupt_stops_the_pool_without_orphans",
                       "test_local_dask_cluster",
                       "test_local_worker_that_dies_is_retried_and_resumes",
                       "test_progress_reports_from_workers_and_in_process",
                       "test_task_that_always_kills_its_worker_gives_a_clear_error"},
    "test_fields": {"test_annulus_fields_decay_from_the_inner_wall_and_balance_the_wall_torque",
                    "test_flowing_packing_is_hypostatic_and_loses_contacts_with_I",
                    "test_sliding_fraction_and_fluctuations_grow_with_shear_rate",
                    "test_local_rheology_agrees_with_the_point_values",
                    "test_fluidity_agrees_with_the_ngf_solution_of_the_measured_mu_field",
                    "test_snapshot_contacts_of_a_resumed_point_equal_an_uninterrupted_one"},
    "test_fit": {"test_real_runs_structure"},
    "test_hostile_inputs": {"test_a_truncated_packing_file_is_rebuilt"},
    "test_time_units": {"test_only_time_at_the_specs_servo_gain_counts_toward_a_chute_window"},
    "test_hard_cases": {"test_chute_below_mu_s_started_from_rest_stays_static",
                        "test_dense_packing_stops_coming_to_rest_above_the_stable_dt",
                        "test_float32_cannot_hold_stiff_overlaps_in_a_paper_size_box",
                        "test_periodic_crossings_at_high_speed_match_the_rest_frame"},
    "test_interop": {"test_cli_export_dump_all_and_xyz_frame",
                     "test_export_lammps_of_stored_point_matches_scene"},
    "test_long_run": {"test_on_a_terminal_yes_starts_and_dash_dash_yes_does_not_ask"},
    "test_ngf_thresholds": {"test_continuity_across_mpmath_limit",
                            "test_large_size_airy_asymptote",
                            "test_root_is_the_smallest_above_mu_s", "test_small_size_limit",
                            "test_sweep_sizes_1_to_1e5"},
    "test_report_files": {"test_check_cost_prints_the_estimate_and_runs_nothing"},
    "test_runlog": {"test_the_log_grows_while_the_points_run", "test_live_dump_every_third_row",
                    "test_results_and_report_say_when_the_pressure_is_off",
                    "test_observed_point_is_bitwise_and_a_resume_continues_log_and_dump",
                    "test_a_ramp_logs_each_held_step_and_its_verdict"},
    "test_scenes_annulus": {"test_prepared_packing_is_at_wall_pressure_and_static",
                            "test_slow_shear_torque_opposes_rotation_and_ring_holds_pressure"},
    "test_scenes_inclined": {"test_layer_arrests_well_below_mu_s",
                             "test_runner_plan_bounds_ngf_and_report",
                             "test_settled_layer_at_rest_is_lithostatic",
                             "test_layer_flows_well_above_threshold"},
    "test_store": {"test_concurrent_writers_to_different_points",
                   "test_frames_appended_in_batches_read_back_as_one_at_a_time"},
    "test_store_open": {"test_store_opens_with_zarr_and_xarray_alone",
                        "test_store_opens_in_an_environment_with_only_zarr_and_xarray"},
}


def pytest_collection_modifyitems(config, items):
    """Mark ``slow`` what SLOW_MODULES and SLOW_TESTS name, and every test that takes LAMMPS
    (``lmp``): `make test-fast` (``-m "not slow"``) is the rest, `make test` all of it."""
    slow = pytest.mark.slow
    for item in items:
        module = item.path.stem
        name = getattr(item, "originalname", item.name)
        if (module in SLOW_MODULES or name in SLOW_TESTS.get(module, ())
                or "lmp" in getattr(item, "fixturenames", ())):
            item.add_marker(slow)


@pytest.fixture(scope="session", autouse=True)
def granflow_cache(tmp_path_factory):
    """The session's packing cache (``$GRANFLOW_CACHE`` for this process and its children)."""
    d = _session_cache(tmp_path_factory)
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("GRANFLOW_CACHE", str(d))
        yield d


@pytest.fixture(autouse=True)
def _environment_per_test():
    """Each test gets the session's environment back: a test that runs ``granflow run --quiet``
    in-process must not make the subprocesses of a later test (here or in the same xdist
    worker) quiet -- a leaked GRANFLOW_QUIET once hid the progress lines test_stop reads."""
    saved = dict(os.environ)
    yield
    if os.environ != saved:
        os.environ.clear()
        os.environ.update(saved)


@pytest.fixture
def lmp() -> str:
    """The path of LAMMPS's ``lmp`` (skip, or fail under GRANFLOW_REQUIRE_LAMMPS=1, without)."""
    return lammps_executable()


#: the tiny planar-shear point of tiny_shear_point (~5e6 grain-steps, 20 snapshots); the
#: modules that compare with it (test_runlog, test_runner_dem) use these same overrides
TINY_SHEAR = {"geometry.sizes": [10.0], "geometry.length_over_d": 10.0, "sweep.v_tilde": [0.1],
              "run.dt_over_tau_c": 0.05, "run.steady_displacement_over_d": 20.0,
              "run.average_displacement_over_d": 20.0, "run.snapshots": 20}


@pytest.fixture(scope="session")
def tiny_shear_point(tmp_path_factory):
    """TINY_SHEAR run once, uninterrupted and unobserved (no run.log, no dump), into
    ``folder/store.zarr``: {"overrides", "folder", "task", "result"}.  Read it, never write to
    it: later tests of the session see the same folder."""
    from granflow.runner.sweep import plan, run_task
    from granflow.spec import load_spec
    from granflow.store import RunStore

    shear = Path(__file__).resolve().parents[1] / "experiments" / "planar_shear.toml"
    folder = tmp_path_factory.mktemp("tiny-shear-point")
    spec = load_spec(shear, overrides=TINY_SHEAR)
    store = folder / "store.zarr"
    RunStore.create(str(store), spec.to_dict(), {})
    (task,) = plan(spec, {"path": str(shear), "profile": None, "overrides": TINY_SHEAR},
                   str(store))
    return {"overrides": dict(TINY_SHEAR), "folder": folder, "task": task,
            "result": run_task(task)}
