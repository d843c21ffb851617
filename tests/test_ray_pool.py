"""The Ray backend of the stages' job pools (`workers.backend: ray`) on a private 2-CPU Ray
instance: the same results as the local pool, in job order or as finished; a job's own error
named; a killed worker's job retried by Ray with nothing lost, or, retries spent, an error
naming it; the tasks still running stopped when a job fails; and the experts stage and an
evaluation byte-identical to the local backend's."""

from pathlib import Path

import pytest
import yaml

from wizard_core.io.config import ConfigError, from_dict
from wizard_core.io.workers import WorkerDied, WorkersConfig, run_jobs

ROOT = Path(__file__).resolve().parents[1]
RAY = WorkersConfig(backend="ray", max_retries=1)


def test_the_workers_section_names_bad_values():
    assert from_dict(WorkersConfig, {}, "workers").backend == "local"
    with pytest.raises(ConfigError, match="slurm"):
        from_dict(WorkersConfig, {"backend": "slurm"}, "workers")
    with pytest.raises(ConfigError, match="pretrain"):
        from_dict(WorkersConfig, {"stages": {"pretrain": {"gpus": 1}}}, "workers")
    with pytest.raises(ConfigError, match="gpus"):
        from_dict(WorkersConfig, {"resources": {"gpus": -1}}, "workers")
    cfg = from_dict(WorkersConfig, {"backend": "ray", "stages": {"experts": {"gpus": 1}}}, "workers")
    assert cfg.resources_for("experts").gpus == 1 and cfg.resources_for("evaluate").gpus == 0


def test_an_address_nothing_answers_at_is_an_error_naming_it():
    import socket

    from wizard_core.io.ray_pool import RayUnavailable, _check_reachable

    with socket.socket() as s:  # a port that was free a moment ago
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    with pytest.raises(RayUnavailable, match=f"127.0.0.1:{port}"):
        _check_reachable(f"127.0.0.1:{port}", timeout=2)


def test_a_job_function_the_workers_cannot_import_is_an_error_naming_it():
    from wizard_core.errors import UserError

    with pytest.raises(UserError, match="lambda"):
        list(run_jobs(lambda x: x, [1, 2], 2, pool=RAY))  # raised before any Ray instance starts


@pytest.fixture(scope="module")
def ray_instance():
    from wizard_core.io.ray_pool import connect

    ray = connect(RAY, num_cpus=2)
    yield ray
    ray.shutdown()


@pytest.fixture
def jobs_module(monkeypatch):
    monkeypatch.syspath_prepend(str(Path(__file__).parent / "helpers"))  # the driver's path reaches each task
    import worker_jobs

    return worker_jobs


def test_results_in_order_or_as_finished_and_errors_named(ray_instance, jobs_module):
    assert list(run_jobs(jobs_module.square_or_die, range(6), 2, ordered=True, pool=RAY)) == [x * x for x in range(6)]
    assert sorted(run_jobs(jobs_module.square_or_die, range(6), 1, pool=RAY)) == [x * x for x in range(6)]
    with pytest.raises(ValueError, match="bad job 1") as e:
        list(run_jobs(jobs_module.fail_odd, [2, 1, 4], 2, ordered=True, pool=RAY, describe=lambda j: f"task {j}"))
    assert any("task 1" in n for n in e.value.__notes__)


def test_a_killed_workers_job_is_retried_and_nothing_is_lost(ray_instance, jobs_module, tmp_path):
    jobs = [(x, str(tmp_path / f"died{x}")) for x in (0, -1, 2, -3, 4)]
    assert list(run_jobs(jobs_module.square_or_die_once, jobs, 2, ordered=True, pool=RAY)) == [0, 1, 4, 9, 16]
    assert (tmp_path / "died-1").is_file() and (tmp_path / "died-3").is_file()  # each died once, then reran


def test_spent_retries_name_the_job_and_keep_what_finished(ray_instance, jobs_module):
    got = []
    no_retry = WorkersConfig(backend="ray", max_retries=0)
    with pytest.raises(WorkerDied, match=r"task -1 died and 0 retries"):
        for r in run_jobs(jobs_module.square_or_die, [0, -1, 2], 2, ordered=True, pool=no_retry,
                          describe=lambda j: f"task {j}"):
            got.append(r)
    assert got == [0]


@pytest.mark.parametrize("private", [True, False], ids=["shut-down", "cancelled"])
def test_an_error_stops_the_tasks_still_running(ray_instance, jobs_module, tmp_path, monkeypatch, private):
    import time

    from wizard_core.io import ray_pool

    if not private:  # as on a cluster: the instance stays up and the sibling is cancelled
        monkeypatch.setattr(ray_pool, "_private", False)

    def running(pid: int) -> bool:
        try:
            state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
        except FileNotFoundError:
            return False
        return state not in ("Z", "X")  # a zombie has stopped

    jobs = [(600, str(tmp_path)), (0, str(tmp_path))]  # job 0 raises once its sibling is sleeping
    with pytest.raises(ValueError, match="bad job 0"):
        list(run_jobs(jobs_module.fail_beside_a_sleeper, jobs, 2, pool=RAY))
    pid = int((tmp_path / "pid").read_text())
    deadline = time.monotonic() + 60
    while running(pid) and time.monotonic() < deadline:
        time.sleep(0.2)
    assert not running(pid), "the sibling's 600-s job still runs after the error"
    assert list(run_jobs(jobs_module.square_or_die, [3], 1, pool=RAY)) == [9]  # the pool works again after it


@pytest.mark.sim
def test_experts_and_evaluation_on_ray_are_byte_identical_to_local(ray_instance, tiny_backbone, tmp_path, monkeypatch):
    import pyarrow.parquet as pq
    from pipeline_fixtures import make_demos

    from wizard_core.evaluate.protocol import EvalConfig
    from wizard_core.evaluate.stage import evaluate_fold
    from wizard_core.experts.stage import run_experts
    from wizard_core.io import ray_pool
    from wizard_core.io.profiles import render_profile

    on_ray = []
    real = ray_pool.run_on_ray

    def spy(fn, jobs, cfg, stage, *a):
        on_ray.append(stage)
        return real(fn, jobs, cfg, stage, *a)

    monkeypatch.setattr(ray_pool, "run_on_ray", spy)
    demos = make_demos(tmp_path / "demos", "libero_goal").parent
    bb = tiny_backbone.save(tmp_path / "backbone")
    experts, evals = {}, {}
    for backend in ("local", "ray"):
        p = render_profile("smoke", ROOT)
        p["lora"]["rank"] = 4
        p["workers"]["backend"] = backend
        params = tmp_path / f"params-{backend}.yaml"
        params.write_text(yaml.safe_dump(p))
        res = run_experts("libero_goal", params, 1, demos, bb, tmp_path / backend / "experts", tmp_path / "snaps", workers=2)
        files = sorted((tmp_path / backend / "experts").rglob("adapter_model.safetensors"))
        assert len(files) == len(res) == 2
        experts[backend] = {f.relative_to(tmp_path / backend): f.read_bytes() for f in files}
        roots = {"experts": tmp_path / backend / "experts", "demos": demos,
                 "baselines": tmp_path / "none", "generated": tmp_path / "none"}
        cfg = EvalConfig(methods=["base", "expert"], init_states=2, workers=2, image_size=32, max_steps=15,
                         videos_per_method=0)
        out = tmp_path / backend / "eval"
        evaluate_fold("goal", cfg, roots, bb, out, tasks=["libero_goal/01"], progress=False,
                      pool=from_dict(WorkersConfig, p["workers"], "workers"))
        evals[backend] = {f: (out / f).read_bytes() for f in ("episodes.parquet", "offline.json", "metrics.json")}
        rows = pq.read_table(out / "episodes.parquet").to_pylist()
        assert len(rows) == 4 and not [r for r in rows if r["failure"].startswith("error")], rows
    assert on_ray == ["experts", "evaluate"]  # the ray pass ran both stages' jobs on Ray, the local one none
    assert experts["local"] == experts["ray"], "an expert trained on Ray differs from the local pool's"
    assert evals["local"] == evals["ray"], "the evaluation on Ray differs from the local pool's"
