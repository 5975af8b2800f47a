import os
import shutil
import sys
from pathlib import Path

import pytest

# The tests mirror the package (tests/<area>/test_*.py); the helpers every area imports stay here:
# shapes.py (test meshes), gphoto2_standin.py and ur_rtde_standin.py (the device libraries' stand-ins).
sys.path.insert(0, str(Path(__file__).resolve().parent))

# Keep tests on one BLAS/OpenCV thread unless a test asks otherwise: 2 cores, noisy machines.
os.environ.setdefault("OMP_NUM_THREADS", "1")
# OpenCV's own pool and Mesa's llvmpipe (the twin's renderer) spin up a thread per core in every process; with
# three test workers and their subprocesses on 2 cores that oversubscribes: about 10 % more CPU for the same work.
os.environ.setdefault("OPENCV_FOR_THREADS_NUM", "1")
os.environ.setdefault("LP_NUM_THREADS", "1")

FIXTURE_WORKSPACE = Path(__file__).resolve().parent.parent / "fixtures" / "workspace"

#: The fast loop (``pytest -m "not slow"``) leaves these out; the README's full run keeps them.
#: Modules whose tests are end to end: the twin's runs, the browser, the cluster, the docs build.
SLOW_MODULES = {"test_docs.py", "test_inspect_live.py", "test_inspect_twin.py", "test_twin_cad.py", "test_plan_methods.py", "test_plan_select.py",
                "test_plan_large.py", "test_plan_support.py", "test_plan_masks.py",
                "test_ui_page.py", "test_cluster.py", "test_demo_twin.py", "test_ui_security_page.py", "test_ui_capture_page.py"}
#: And each test elsewhere that took 1.5 s or more (``pytest --durations=0``, 24 Dec 2026, this machine).
SLOW_TESTS = {
    "test_light_blind.py::test_light_blind_grip_rolls_ignore_the_glare_the_light_aware_ones_dodge",
    "test_plan_glare.py::test_the_arm_cell_plans_views_for_glare_free_surface",
    "test_light_blind.py::test_light_blind_plan_keeps_the_view_the_light_aware_plan_replans",
    "test_usable_coverage.py::test_the_twins_measured_coverage_agrees_with_the_plans_prediction",
    "test_usable_coverage.py::test_the_demo_command_shows_the_usable_coverage_at_80_columns_and_in_its_json",
    "test_cli_core.py::test_register_rejected_fit_exits_1_with_null_matrix",
    "test_flow.py::test_capture_through_the_daemon_then_process",
    "test_regress.py::test_compare_measures_against_ground_truth",
    "test_daemon.py::test_concurrent_clients_are_serialized",
    "test_synth.py::test_make_fixture_set_is_deterministic",
    "test_synth.py::test_committed_fixture_set_matches_its_truth",
    "test_waypoints.py::test_the_flat_demo_part_is_what_the_generator_makes_and_is_replayable",
    "test_capture_setups.py::test_a_reshoot_pass_starts_in_the_setup_the_part_is_in",
    "test_report.py::test_report_is_self_contained_and_lists_every_shot",
    "test_calibrate.py::test_a_fault_leaves_the_existing_set_untouched_and_the_next_run_resumes",
    "test_process_batch.py::test_process_and_report_never_import_matplotlib",
    "test_capture.py::test_capture_and_calibrate_show_a_progress_bar",
    "test_plan_cli.py::test_figure",
    "test_cli_core.py::test_process_exits_1_when_anything_is_quarantined",
    "test_twin_variation.py::test_the_same_run_name_and_seed_reproduce_the_run_and_another_run_differs",
    "test_own_part.py::test_waypoints_show_the_planned_views_in_either_mount",
    "test_twin_variation.py::test_the_flat_scenes_parts_share_less_texture_as_the_share_grows",
    "test_shot_path.py::test_one_worker_function_runs_every_shot_live_in_the_batch_and_on_a_cluster",
    "test_plan_covering.py::test_refined_start_gives_a_sphere_lattice_its_twelve_pentagons_only",
    "test_process.py::test_two_workers_give_the_same_rows_as_one",
    "test_own_part.py::test_capture_refuses_waypoints_planned_for_another_mount_or_tool",
    "test_twin_register_limits.py::test_a_pair_rotated_15_deg_is_refused_by_default_and_served_with_no_limits",
    "test_cli_core.py::test_process_json_gives_numbers_as_numbers",
    "test_capture_setups.py::test_an_unanswered_turn_stops_the_run_and_resume_with_yes_goes_on",
    "test_capture_setups.py::test_the_arm_goes_home_before_the_part_is_turned",
    "test_ui_setups_page.py::test_the_3d_view_colours_and_names_the_views_by_setup",
    "test_calibrate.py::test_recalibration_keeps_the_previous_set_as_a_dated_backup",
    "test_process.py::test_full_disk_fails_each_write_clearly_and_keeps_going",
    "test_extras.py::test_a_processing_pc_needs_no_extra",
    "test_plan_covering.py::test_only_smooth_closed_parts_get_the_refined_start",
    "test_calibrate.py::test_masks_preview_outlines_each_mask",
    "test_capture.py::test_protective_stop_keeps_shots_and_resume_shoots_only_the_missing",
    "test_cli_help.py::test_the_pool_is_warmed_only_for_a_command_that_processes",
    "test_process_batch.py::test_two_run_folders_writing_one_dataset_folder_are_refused_and_the_rest_goes_on",
    "test_cli_core.py::test_bad_input_is_one_line_above_the_table_at_80_columns",
    "test_register.py::test_real_photographs_at_least_as_well_as_plain_recipe",
    "test_calibrate.py::test_only_missing_shoots_just_those",
    "test_register.py::test_wrong_region_is_rejected",
    "test_plan_cli.py::test_cover_plan_does_not_import_sklearn",
    "test_capture.py::test_reshoot_gives_up_after_k_attempts",
    "test_ui_capture.py::test_a_server_going_down_pauses_its_capture_and_waits_for_it",
    "test_plan_setups.py::test_setups_plan_is_deterministic_byte_for_byte",
    "test_plan_setups.py::test_a_rooted_vane_needs_two_setups_and_one_is_todays_plan",
    "test_plan_setups.py::test_a_box_bottom_face_is_covered_only_by_a_second_setup",
    "test_plan_setups.py::test_cli_setups_prints_the_union_and_writes_json",
    "test_capture_setups.py::test_regions_are_shot_setup_by_setup_with_a_prompt_between",
    "test_camera_sim.py::test_cli_test_shot_works_in_the_shipped_workspace",
    "test_capture.py::test_calibrate_dry_run_and_nothing_to_do_print_json",
    "test_plan_cli.py::test_json_prints_the_plan_on_stdout_and_json_out_writes_it",
    "test_ui_capture.py::test_start_pause_and_resume_a_sim_capture",
    "test_ui_capture.py::test_a_real_robot_waits_for_the_page_and_a_no_moves_nothing",
    "test_ui_capture.py::test_stop_ends_the_run_at_once_and_keeps_its_shots",
    "test_cli_core.py::test_process_command_writes_dataset_and_resumes",
    "test_cli_core.py::test_register_json_is_one_object_with_the_true_matrix",
    "test_cli_plan_imports.py::test_plan_command_does_not_load_opencv",
    "test_daemon.py::test_client_killed_mid_shot_loses_nothing",
    "test_daemon.py::test_sigterm_mid_shot_finishes_the_shot_then_exits",
    "test_flow.py::test_demo_command_calibrates_captures_processes_and_summarises",
    "test_flow.py::test_whole_flow_on_the_sim_cell",
    "test_own_part.py::test_calibration_refuses_an_image_that_shows_no_part",
    "test_own_part.py::test_cli_writes_masks_of_the_part_in_focus",
    "test_own_part.py::test_grip_poses_dodge_glare_by_their_roll",
    "test_own_part.py::test_masks_leave_out_the_glare_the_twin_renders",
    "test_own_part.py::test_rehearsal_predicts_each_region_before_the_robot_moves",
    "test_own_part.py::test_gripper_cell_plans_again_the_views_no_grip_pose_shows_the_camera",
    "test_plan_cell_pose.py::test_cell_pose_and_tool_are_used_and_recorded",
    "test_plan_budget.py::test_bound_hit_at_ordering_keeps_the_tsp_order_and_checks_its_moves",
    "test_plan_cli.py::test_part_toml_regions_written_loadable_and_protected",
    "test_plan_cycle.py::test_plan_route_times_are_the_sim_robots_at_the_cells_motion",
    "test_replan.py::test_planner_uses_no_view_near_a_banned_one",
    "test_replan.py::test_rehearse_replans_the_edge_on_views_away_and_every_region_is_predicted_ok",
    "test_plan_reach.py::test_order_beats_zsort_and_uses_joints_with_reach",
    "test_plan_reach.py::test_plan_with_reach_is_deterministic_and_consistent",
    "test_plan_surface.py::test_cli_creates_part_toml_with_the_mesh_and_reads_its_select_key",
    "test_pool.py::test_workers_and_helpers_exit_when_the_command_is_killed",
    "test_process.py::test_changed_part_definition_invalidates_previous_results",
    "test_process.py::test_corrupt_feature_cache_is_rebuilt",
    "test_process.py::test_rerun_skips_done_shots_and_force_redoes_them",
    "test_process_batch.py::test_cli_many_runs_one_summary_and_json_covering_all",
    "test_process_edges.py::test_a_failed_output_is_removed_once_manifest_csv_durably_says_failed",
    "test_process_edges.py::test_a_shot_with_a_bad_region_is_refused_with_its_reason_and_the_run_goes_on",
    "test_process_edges.py::test_force_on_a_full_disk_never_removes_an_output_that_manifest_csv_still_calls_ok",
    "test_process_edges.py::test_the_cli_refuses_a_bad_region_by_itself_and_exits_1",
    "test_process_edges.py::test_the_report_does_not_decode_a_shot_whose_bytes_changed_since_it_was_processed",
    "test_process_edges.py::test_the_report_never_decodes_a_refused_shot_and_shows_a_placeholder",
    "test_process_batch.py::test_many_runs_each_once_one_pool_same_records_as_alone",
    "test_process_batch.py::test_report_comes_from_the_workers_thumbnails_without_the_shots",
    "test_qa.py::test_pipeline_flags_known_defects_and_strict_quarantines",
    "test_register.py::test_full_size_tilt_is_detected_by_auto",
    "test_register.py::test_low_texture_beats_plain_recipe",
    "test_regress.py::test_cli_fails_when_the_code_changes_the_outputs",
    "test_regress.py::test_committed_fixtures_pass",
    "test_report.py::test_report_in_headless_chromium",
    "test_twin_register_limits.py::test_register_part_uses_that_parts_limits",
    "test_ui_api.py::test_plan_selection_and_write_regions",
    "test_ui_limits.py::test_a_finished_plan_is_kept_until_written_however_many_follow",
    "test_ui_live.py::test_page_follows_a_capture_with_live_processing",
    "test_ui_plan.py::test_plan_job_plans_within_its_bound",
    "test_twin_visits.py::test_a_capture_named_like_its_calibration_registers",
    "test_twin_residual.py::test_the_pose_warp_holds_across_two_parts_of_one_design",
    # 1.8-1.9 s of CPU each, measured alone (24 Dec 2026, loaded machine: CPU, not wall)
    "test_capture.py::test_reshoot_retakes_a_quarantined_region_and_the_manifest_uses_the_retake",
    "test_capture.py::test_sigterm_finishes_the_step_in_flight_then_stops_resumably",
    "test_cli_core.py::test_register_model_option_is_honoured",
}


#: The modules that take longest, started first (xdist's scheduler then fills the workers' tails with short
#: files; addopts keep this order with --no-loadscope-reorder). Longest first, as measured on 25 Dec.
RUN_FIRST = ("test_docs.py", "test_inspect_twin.py", "test_twin_cad.py", "test_ui_page.py", "test_ui_capture_page.py",
             "test_plan_surface.py", "test_own_part.py", "test_process.py", "test_plan_select.py")


def pytest_collection_modifyitems(config, items):
    """Mark :data:`SLOW_MODULES` and :data:`SLOW_TESTS` slow; a listed test that no longer exists is an error.
    Put the :data:`RUN_FIRST` modules first, in that order (the rest keep theirs)."""
    rank = {m: i for i, m in enumerate(RUN_FIRST)}
    items.sort(key=lambda it: rank.get(it.path.name, len(RUN_FIRST)))
    seen = set()
    for item in items:
        name = f"{item.path.name}::{getattr(item, 'originalname', item.name)}"
        if item.path.name in SLOW_MODULES or name in SLOW_TESTS:
            item.add_marker(pytest.mark.slow)
            seen.add(name)
    collected = {item.path.name for item in items}
    gone = sorted(n for n in SLOW_TESTS if n.split("::")[0] in collected and n not in seen)
    whole_run = (not config.option.keyword and config.option.markexpr in ("", "not hardware")
                 and not any("::" in str(a) for a in config.args))  # node ids select single tests
    if gone and whole_run:
        raise pytest.UsageError(f"tests/conftest.py SLOW_TESTS names tests that no longer exist: {', '.join(gone)}")


@pytest.fixture(scope="session")
def warm_fixture_workspace(tmp_path_factory):
    """A copy of the committed fixture workspace whose calibration features are
    already cached (.imgpipe-cache/), as after a first run. Copy it, don't change it."""
    from imgpipe.dataset.process import process_run
    from imgpipe.workspace import Workspace

    root = tmp_path_factory.mktemp("warm") / "ws"
    shutil.copytree(FIXTURE_WORKSPACE, root)
    process_run(root / "capture" / "part_1" / "fixture", workspace=Workspace(root), workers=1, report=False)
    shutil.rmtree(root / "dataset")
    return root


@pytest.fixture(scope="session")
def disc_stl(tmp_path_factory):
    """A 6 mm x 160 mm disc as an STL file (the plan CLI tests)."""
    import shapes

    p = tmp_path_factory.mktemp("mesh") / "disc.stl"
    shapes.disc(6.0, radius_mm=80.0).export(p)
    return p
