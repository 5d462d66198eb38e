"""The dashboard in a real headless Chromium (Playwright), over results written by the real
writer; and it listens on 127.0.0.1 only by default."""

from __future__ import annotations

import argparse
import contextlib
import json
import socket
import subprocess
import sys
import time
import urllib.request
from collections.abc import Iterator
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).parent))

from _results_data import reports, trial_config, write_heldout_run, write_run

from amr_ray.results import lease
from amr_ray.results.writer import write_trial
from amr_ray.views import dashboard
from tests._service import free_port

pytestmark = pytest.mark.e2e

CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--disable-quic",
    "--no-first-run",
]
ARTIFACTS = Path(__file__).resolve().parents[1] / "artifacts"


def _wait_healthy(proc: subprocess.Popen, port: int, timeout: float = 60.0) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise RuntimeError(f"dashboard exited with {proc.returncode}")
        try:
            with urllib.request.urlopen(f"http://127.0.0.1:{port}/_stcore/health", timeout=2) as r:
                if r.status == 200:
                    return
        except OSError:
            time.sleep(0.3)
    raise TimeoutError("dashboard did not come up")


def _stop(proc: subprocess.Popen) -> None:
    proc.terminate()
    try:
        proc.wait(timeout=15)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()


@contextlib.contextmanager
def _serve(results: str, port: int) -> Iterator[subprocess.Popen]:
    proc = dashboard.start(results, port=port)  # host: the default
    try:
        _wait_healthy(proc, port)
        yield proc
    finally:
        _stop(proc)


@pytest.fixture(scope="module")
def store(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Path]:
    root = tmp_path_factory.mktemp("store")
    # a run in progress (generation 2 of 3 partly written) and a finished one
    write_run(
        str(root),
        generations=3,
        population=4,
        baseline=2,
        episodes=6,
        written_generations=2,
        partial_last=2,
        fail=("g001-amr-02",),
        finish=False,
    )
    write_run(str(root), name="ant-test", env="Ant-v5", generations=2, population=2, baseline=1)
    write_heldout_run(str(root))  # an `amr-ray evaluate` of reacher-test
    # the run in progress has a live driver: this process holds its lease (results/lease.py),
    # so the dashboard reads it as running and keeps refreshing it
    with lease.acquire(str(root / "reacher-test")):
        yield root


@pytest.fixture(scope="module")
def server(store: Path) -> Iterator[int]:
    port = free_port()
    with _serve(str(store), port):
        yield port


@pytest.fixture(scope="module")
def browser() -> Iterator[object]:
    if not Path(CHROMIUM).exists():
        pytest.skip("no /usr/bin/chromium (apt-get install -y chromium)")
    sync_api = pytest.importorskip("playwright.sync_api")
    with sync_api.sync_playwright() as p:
        b = p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
        yield b
        b.close()


def _open(browser: object, port: int) -> tuple[object, list[str], list[str]]:
    page = browser.new_page(viewport={"width": 1400, "height": 2200})
    errors: list[str] = []
    external: list[str] = []
    page.on("pageerror", lambda e: errors.append(str(e)))
    local = (f"http://127.0.0.1:{port}", f"ws://127.0.0.1:{port}", "data:", "blob:", "about:")
    page.on("request", lambda r: None if r.url.startswith(local) else external.append(r.url))
    page.goto(f"http://127.0.0.1:{port}/")
    return page, errors, external


def test_dashboard_renders_and_filters(browser: object, server: int, store: Path) -> None:
    from playwright.sync_api import expect

    results = store / "reacher-test" / "results"
    exp = json.loads((results / "run.json").read_text())["config"]
    page, errors, external = _open(browser, server)
    page.wait_for_selector(".vega-embed canvas, .vega-embed svg", timeout=60_000)
    # two runs: pick the one in progress
    runs = page.get_by_role("combobox", name="run / environment")
    expect(runs).to_have_value("ant-test (Ant-v5)")
    runs.click()
    page.get_by_role("option", name="reacher-test (Reacher-v5)").click()
    expect(page.get_by_text("Generation 3 of 3 (g002)", exact=False)).to_be_visible(timeout=30_000)
    expect(page.get_by_text("running", exact=False).first).to_be_visible()
    expect(page.get_by_text("2 / 3")).to_be_visible()  # generations complete
    page.wait_for_timeout(1500)
    charts = page.locator(".vega-embed")
    assert charts.count() >= 3
    rendered = page.locator(".vega-embed canvas, .vega-embed svg")
    assert rendered.count() >= 3
    # the fitness chart (SVG): AMR and baseline series over the generations
    expect(page.get_by_text("baseline (pooled)")).to_be_visible()
    # the room check (SPEC §3b) stands above the comparisons: Reacher has a noise ceiling
    expect(page.get_by_text("Room check", exact=False).first).to_be_visible()
    expect(page.get_by_text("noise ceiling: the best learning score", exact=False)).to_be_visible()
    labels = charts.first.locator("svg text").evaluate_all("ts => ts.map(t => t.textContent)")
    assert {"AMR", "baseline", "AMR best", "generation"} <= set(labels), labels
    assert {"0", "1", "2"} <= set(labels)  # generation ticks
    ARTIFACTS.mkdir(exist_ok=True)
    page.screenshot(path=str(ARTIFACTS / "dashboard.png"), full_page=True)

    page.get_by_role("tab", name="Trials").click()
    expect(page.get_by_text("Showing 14 of 14 trials", exact=False)).to_be_visible()
    page.locator(".st-key-arm_filter").get_by_text("baseline", exact=True).click()
    expect(page.get_by_text("Showing 4 of 14 trials", exact=False)).to_be_visible()
    page.screenshot(path=str(ARTIFACTS / "dashboard-trials.png"), full_page=True)

    for tab in ("Learning curves", "Genomes", "Lineage"):
        page.get_by_role("tab", name=tab).click()
        page.wait_for_timeout(800)
    expect(page.get_by_text("Lineage of the best agent", exact=False)).to_be_visible()
    page.screenshot(path=str(ARTIFACTS / "dashboard-lineage.png"), full_page=True)

    # the run writes one more trial: the page refreshes itself
    expect(page.get_by_text("14 / 18")).to_be_visible()
    cfg = trial_config(exp, 2, "amr", 2, genome=[0.0] * 25, parent_ids=[])
    assert write_trial(str(results), cfg, list(reports(cfg, 6))[-1])
    expect(page.get_by_text("15 / 18")).to_be_visible(timeout=20_000)
    assert errors == []
    assert external == []  # no CDN, no telemetry
    page.close()


def _svg_texts(locator: object) -> set[str]:
    return set(locator.locator("svg text").evaluate_all("ts => ts.map(t => t.textContent)"))


def test_dashboard_evaluation_view(browser: object, server: int) -> None:
    from playwright.sync_api import expect

    page, errors, external = _open(browser, server)
    page.wait_for_selector(".vega-embed canvas, .vega-embed svg", timeout=60_000)
    runs = page.get_by_role("combobox", name="run / environment")
    runs.click()
    page.get_by_role("option", name="reacher-eval (Reacher-v5)").click()
    expect(page.get_by_text("Generation 1 of 1 (g000)", exact=False)).to_be_visible(timeout=30_000)
    page.get_by_role("tab", name="Evaluation").click()
    expect(page.get_by_text("Held-out evaluation", exact=False).first).to_be_visible()
    expect(page.get_by_text("top 2 by score, 6 fresh seeds", exact=False)).to_be_visible()
    # (a rerun keeps the previous run's elements until it is done: wait for them to go)
    paired = page.get_by_text("Paired differences with 95% CIs (learning score", exact=False)
    expect(paired).to_have_count(1, timeout=30_000)
    expect(paired).to_be_visible()
    panel = page.get_by_role("tabpanel", name="Evaluation")
    charts = panel.locator(".vega-embed")
    expect(charts.nth(1)).to_be_visible(timeout=30_000)  # differences, then curves
    page.wait_for_timeout(1500)
    diff_labels = _svg_texts(charts.nth(0))
    assert {
        "AMR - baseline",
        "shift - baseline",
        "AMR - shift",
        "AMR - random genome",
    } <= diff_labels, sorted(diff_labels)
    assert {"#0 g002-amr-03", "#1 g002-amr-02"} <= diff_labels, diff_labels
    assert "paired difference X - Y (95% CI)" in diff_labels
    curve_labels = _svg_texts(charts.nth(1))
    assert "learning episodes before the evaluation" in curve_labels, curve_labels
    assert {"AMR g002-amr-03", "baseline", "random genome", "shift g002-amr-02"} <= curve_labels
    # genome 1's shift control lost two seeds: n = 4, no CI
    expect(panel.get_by_text("n too small").first).to_be_visible()
    ARTIFACTS.mkdir(exist_ok=True)
    page.screenshot(path=str(ARTIFACTS / "dashboard-evaluation.png"), full_page=True)
    panel.get_by_text("final evaluation", exact=True).click()
    expect(
        page.get_by_text("Paired differences with 95% CIs (final evaluation", exact=False)
    ).to_be_visible()

    # the source run's Evaluation view: in-run (unselected offspring: not selection-biased),
    # pointing at the held-out run
    runs.click()
    page.get_by_role("option", name="reacher-test (Reacher-v5)").click()
    expect(page.get_by_text("Generation 3 of 3 (g002)", exact=False)).to_be_visible(timeout=30_000)
    page.get_by_role("tab", name="Evaluation").click()
    in_run = page.get_by_text("In-run comparisons — not selection-biased", exact=False)
    expect(in_run).to_have_count(1, timeout=30_000)
    expect(in_run).to_be_visible()
    expect(
        page.get_by_text("Held-out evaluation of this run: reacher-eval", exact=False)
    ).to_be_visible()
    assert errors == []
    assert external == []
    page.close()


def test_dashboard_empty_store(browser: object, tmp_path: Path) -> None:
    from playwright.sync_api import expect

    port = free_port()
    with _serve(str(tmp_path), port):
        page, errors, _external = _open(browser, port)
        expect(page.get_by_text("No results yet", exact=False)).to_be_visible(timeout=60_000)
        assert errors == []
        page.close()


def _listeners(port: int) -> list[str]:
    """Local addresses (hex, as in /proc/net/tcp*) listening on `port`."""
    out = []
    for table in ("/proc/net/tcp", "/proc/net/tcp6"):
        try:
            lines = Path(table).read_text().splitlines()[1:]
        except OSError:
            continue
        for line in lines:
            local, state = line.split()[1], line.split()[3]
            addr, _, hexport = local.partition(":")
            if state == "0A" and int(hexport, 16) == port:
                out.append(addr)
    return out


def _non_loopback_ipv4() -> str | None:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        try:
            s.connect(("10.255.255.255", 1))  # no packet is sent
            ip = s.getsockname()[0]
        except OSError:
            ip = None
    if ip and not ip.startswith("127."):
        return ip
    try:
        ip = socket.gethostbyname(socket.gethostname())
    except OSError:
        return None
    return None if ip.startswith("127.") else ip


def test_listens_on_loopback_only_by_default(store: Path, server: int) -> None:
    parser = argparse.ArgumentParser()
    dashboard.add_arguments(parser)
    args = parser.parse_args([str(store)])
    assert args.host == "127.0.0.1"
    cmd = dashboard.build_command(args.results)
    assert cmd[cmd.index("--server.address") + 1] == "127.0.0.1"
    assert cmd[cmd.index("--browser.gatherUsageStats") + 1] == "false"

    # the server of the fixture was started with the default host
    addrs = _listeners(server)
    assert addrs and all(a == "0100007F" for a in addrs), addrs
    ip = _non_loopback_ipv4()
    if ip is None:
        pytest.skip("this machine has no non-loopback IPv4 address")
    with pytest.raises(OSError), socket.create_connection((ip, server), timeout=2):
        pass


@pytest.fixture(scope="module")
def agent_store(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A finished run whose trials have real (briefly trained) final actors in agents/."""
    from _agents import actor_of, trained_run

    root = tmp_path_factory.mktemp("agents-store")
    run = trained_run()
    write_run(str(root), name="video-test", generations=1, population=2, baseline=2,
              actor_of=actor_of(run))  # fmt: skip
    return root


def test_dashboard_agent_videos(browser: object, agent_store: Path) -> None:
    """The Agents tab renders the best agent's video on demand (cached beside the results)
    and an AMR agent beside its same-seed baseline; Chromium decodes the videos."""
    from playwright.sync_api import expect

    port = free_port()
    videos_dir = agent_store / "video-test" / "videos"
    with _serve(str(agent_store), port):
        page, errors, external = _open(browser, port)
        page.get_by_role("tab", name="Agents").click(timeout=60_000)
        expect(page.get_by_text("its final policy without exploration noise")).to_be_visible()
        assert page.locator("video").count() == 0  # nothing rendered before it is asked for
        page.get_by_role("button", name="Render the best agent's video").click()
        video = page.locator("video").first
        expect(video).to_be_visible(timeout=120_000)
        expect(page.get_by_text("g000-amr-01 (amr", exact=False).first).to_be_visible()
        expect(page.get_by_text("episode return", exact=False).first).to_be_visible()
        page.wait_for_function(
            "() => { const v = document.querySelector('video'); return v && v.readyState >= 1"
            " && v.duration > 0 && v.videoWidth === 480; }",
            timeout=30_000,
        )
        cached = sorted(p.name for p in videos_dir.glob("*.mp4"))
        assert cached == ["g000-amr-01-run-test-0001-e1-480x352.mp4"], cached
        results = agent_store / "video-test" / "results"
        assert not list(results.rglob("*.mp4"))  # never inside the results tables

        page.get_by_role("button", name="Render side by side").click()
        expect(page.locator("video")).to_have_count(3, timeout=120_000)
        # the rerun after rendering replaces the "not rendered yet" captions; until it has,
        # the baseline's title is on the page twice
        expect(page.get_by_text("not rendered yet", exact=False)).to_have_count(0, timeout=60_000)
        expect(page.get_by_text("g000-baseline-01 (baseline", exact=False)).to_be_visible()
        assert len(list(videos_dir.glob("*.mp4"))) == 2  # the best AMR video is reused
        ARTIFACTS.mkdir(exist_ok=True)
        page.screenshot(path=str(ARTIFACTS / "dashboard-agents.png"), full_page=True)
        page.close()

        # a new visitor sees the cached videos without rendering
        page, errors2, _ = _open(browser, port)
        page.get_by_role("tab", name="Agents").click(timeout=60_000)
        expect(page.locator("video")).to_have_count(3, timeout=30_000)
        page.close()
    assert errors == [] and errors2 == []
    assert external == []
