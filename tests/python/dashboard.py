"""Loads the dashboard in headless Chromium (Debian's chromium + chromium-driver, via selenium):
the live cards of all three modalities (the camera's thumbnail changes between two screenshots,
the settings and QV charts are drawn with points, axes and units, an L4 escalation's outcome is listed, the IMU's attitude and the
cochlea's level are shown), then the lookup table as a heat map; edits a cell through the page and
checks over gRPC (stubs generated from proto/) that the daemon now holds the edit. Saves a
screenshot.

Usage: dashboard.py --http HOST:PORT --grpc HOST:PORT --token TOKEN --screenshot FILE.png
"""
import argparse
import sys
import tempfile
import time
from pathlib import Path

import grpc
from selenium import webdriver
from selenium.webdriver.chrome.service import Service
from selenium.common.exceptions import StaleElementReferenceException, TimeoutException
from selenium.webdriver.common.by import By
from selenium.webdriver.support import expected_conditions as EC
from selenium.webdriver.support.ui import Select, WebDriverWait

sys.path.insert(0, str(Path(__file__).resolve().parent))
from grpc_client import expect, generate  # noqa: E402


def chromium(extra=()):
    o = webdriver.ChromeOptions()
    o.binary_location = "/usr/bin/chromium"
    for a in ["--headless=new", "--no-sandbox", "--disable-dev-shm-usage", "--disable-gpu", "--window-size=1400,2000", *extra]:
        o.add_argument(a)
    return webdriver.Chrome(service=Service("/usr/bin/chromedriver"), options=o)


def click(d, selector, tries=10):
    """Clicks `selector`, again if the page re-rendered it in between (the heat map is redrawn
    every 3 s)."""
    for _ in range(tries):
        try:
            d.find_element(By.CSS_SELECTOR, selector).click()
            return
        except StaleElementReferenceException:
            time.sleep(0.1)
    raise AssertionError(f"{selector} kept being re-rendered")


def text_of(d, selector, tries=10):
    for _ in range(tries):
        try:
            return d.find_element(By.CSS_SELECTOR, selector).text
        except StaleElementReferenceException:
            time.sleep(0.1)
    raise AssertionError(f"{selector} kept being re-rendered")


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--http", required=True)
    ap.add_argument("--grpc", required=True)
    ap.add_argument("--token", required=True)
    ap.add_argument("--screenshot", required=True)
    a = ap.parse_args()
    pb, rpc = generate(Path(__file__).resolve().parents[2] / "proto", Path(tempfile.mkdtemp(prefix="ati-stubs-")))
    policy = rpc.PolicyStub(grpc.insecure_channel(a.grpc))
    before = policy.GetTable(pb.TableRequest(modality="camera"), timeout=5).cells[12]
    target_arm = (before.arm + 3) % 9

    d = chromium()
    try:
        d.get(f"http://{a.http}/#token={a.token}")
        wait = WebDriverWait(d, 30)
        wait.until(EC.presence_of_element_located((By.CSS_SELECTOR, "#heatmap td.cell")))
        # The token is kept in the page and taken out of the address bar (and so out of history).
        expect("token" not in d.current_url, f"the token is still in the address bar: {d.current_url}")
        cells = d.find_elements(By.CSS_SELECTOR, "#heatmap td.cell")
        expect(len(cells) == 25, f"heat map has {len(cells)} cells")
        expect("contexts consolidated" in d.find_element(By.ID, "table-summary").text, "table summary shown")
        # Every modality's table is one selection away: the cochlea's is 3 noise × 3 speech-level contexts.
        names = [o.get_attribute("value") for o in d.find_elements(By.CSS_SELECTOR, "#modality option")]
        expect(names == ["camera", "imu", "cochlea"], f"modality selector lists {names}")
        for name, n in [("cochlea", 9), ("imu", 5), ("camera", 25)]:
            Select(d.find_element(By.ID, "modality")).select_by_value(name)
            wait.until(lambda drv, n=n: len(drv.find_elements(By.CSS_SELECTOR, "#heatmap td.cell")) == n)
        # The live cards: one per modality.
        wait.until(lambda drv: len(drv.find_elements(By.CSS_SELECTOR, "#cards .card")) == 3)
        cam = '#cards .card[data-modality="camera"]'
        # The camera's latest frame, twice: the loop moves on, so the thumbnail changes.
        wait.until(lambda drv: drv.find_element(By.CSS_SELECTOR, cam + " img.thumb").get_attribute("data-frame"))
        thumb = d.find_element(By.CSS_SELECTOR, cam + " img.thumb")
        wait.until(lambda drv: drv.execute_script("return arguments[0].complete && arguments[0].naturalWidth", thumb) == 320)
        first_frame, first_png = thumb.get_attribute("data-frame"), thumb.screenshot_as_png

        def changed(drv):
            # The frame number can move before the new image has been decoded and painted: the
            # picture is what is compared, for as long as the wait allows.
            t = drv.find_element(By.CSS_SELECTOR, cam + " img.thumb")
            loaded = drv.execute_script("return arguments[0].complete && arguments[0].naturalWidth", t) == 320
            return loaded and t.get_attribute("data-frame") != first_frame and t.screenshot_as_png != first_png

        try:
            WebDriverWait(d, 30, ignored_exceptions=(StaleElementReferenceException,)).until(changed)
        except TimeoutException:
            sys.exit(f"FAILED: the thumbnail did not change in 30 s after frame {first_frame}")
        second_frame = d.find_element(By.CSS_SELECTOR, cam + " img.thumb").get_attribute("data-frame")
        # Settings over time: exposure and ISO charts (uPlot) with points, axis labels with units,
        # a legend, and lines drawn on the canvas.
        drawn = """const c = arguments[0], g = c.getContext('2d'), px = g.getImageData(0, 0, c.width, c.height).data;
                   let n = 0; for (let i = 3; i < px.length; i += 4) if (px[i] > 0) n++; return n;"""
        chart = """const u = window.atiCharts[arguments[0]]; if (!u) return null;
                   return { points: u.data[1].filter((v) => v !== null && v !== undefined).length,
                            axes: u.axes.map((a) => a.label), legend: u.root.querySelector('.u-legend').textContent };"""
        wait.until(lambda drv: len(drv.find_elements(By.CSS_SELECTOR, cam + " .settings .uplot")) == 2)
        wait.until(lambda drv: all((drv.execute_script(chart, f"settings/camera/{k}") or {}).get("points", 0) >= 2 for k in ("exposure", "iso")))
        exposure = d.execute_script(chart, "settings/camera/exposure")
        expect(exposure["axes"][:2] == ["s before the latest point (loop clock)", "exposure (s)"], f"exposure chart axes: {exposure['axes']}")
        expect(all(w in exposure["legend"] for w in ("enforced", "L1 alone", "L2 arm")), f"exposure legend: {exposure['legend']!r}")
        wait.until(lambda drv: all(drv.execute_script(drawn, cv) > 200 for cv in drv.find_elements(By.CSS_SELECTOR, cam + " .settings canvas")))
        expect("exposure" in d.find_element(By.CSS_SELECTOR, cam + " .now").text, "the camera's exposure is shown")
        # An escalation to the local L4 and its outcome.
        WebDriverWait(d, 90).until(lambda drv: drv.find_elements(By.CSS_SELECTOR, cam + " table.escalations tbody tr[class^='outcome-']"))
        row = d.find_element(By.CSS_SELECTOR, cam + " table.escalations tbody tr")
        row_text = row.text
        expect(row.find_element(By.CSS_SELECTOR, "td.outcome").text in ("merged", "late", "dropped", "failed", "infeasible"), f"outcome row: {row.text!r}")
        # The IMU's attitude and the cochlea's level and clipping.
        wait.until(lambda drv: "roll" in drv.find_element(By.CSS_SELECTOR, '#cards .card[data-modality="imu"] .extra').text)
        wait.until(lambda drv: "clipping" in drv.find_element(By.CSS_SELECTOR, '#cards .card[data-modality="cochlea"] .now').text)
        # The QV charts appear once the loop has measured frames, each with its unit on the y axis.
        wait.until(lambda drv: len(drv.find_elements(By.CSS_SELECTOR, "#sparklines .qv-chart .uplot")) >= 3)
        wait.until(lambda drv: (drv.execute_script(chart, "qv/camera/estimated_lux") or {}).get("points", 0) >= 2)
        lux = d.execute_script(chart, "qv/camera/estimated_lux")
        expect(lux["axes"][1] == "estimated_lux (lux)", f"lux chart axes: {lux['axes']}")

        click(d, '#heatmap td.cell[data-context="12"]')
        wait.until(EC.visibility_of_element_located((By.ID, "editor")))
        Select(d.find_element(By.ID, "ed-arm")).select_by_value(str(target_arm))
        d.find_element(By.ID, "ed-value").send_keys("0.61")
        d.find_element(By.ID, "ed-set").click()
        wait.until(EC.text_to_be_present_in_element((By.ID, "status"), "set cell 12: done"))
        wait.until(lambda drv: "0.610" in text_of(drv, '#heatmap td.cell[data-context="12"]'))
        cell = text_of(d, '#heatmap td.cell[data-context="12"]')
        expect(f"arm {target_arm}" in cell and "0.610" in cell, f"cell 12 shows the edit: {cell!r}")
        d.execute_script("window.scrollTo(0, 0)")
        Path(a.screenshot).parent.mkdir(parents=True, exist_ok=True)
        d.save_screenshot(a.screenshot)

        # With the write token the page says so; without one, every control that writes is greyed out.
        expect(d.find_element(By.ID, "scope").text == "token: read and write", f"scope badge: {d.find_element(By.ID, 'scope').text!r}")
        d.execute_script("localStorage.removeItem('ati-token')")
        d.get(f"http://{a.http}/")
        wait.until(EC.presence_of_element_located((By.CSS_SELECTOR, "#heatmap td.cell")))
        wait.until(EC.text_to_be_present_in_element((By.ID, "scope"), "no token: read only"))
        for b in ("consolidate", "reset", "mode-learn", "mode-infer"):
            expect(not d.find_element(By.ID, b).is_enabled(), f"#{b} is still enabled without a token")
    finally:
        d.quit()

    after = policy.GetTable(pb.TableRequest(modality="camera"), timeout=5).cells[12]
    expect(after.consolidated and after.arm == target_arm and abs(after.value - 0.61) < 1e-9, f"gRPC sees the edit: {after}")
    print(f"cell 12: arm {before.arm} -> {after.arm}, value {after.value}; thumbnail frames {first_frame} -> {second_frame}; escalation row {row_text!r}; screenshot {a.screenshot}")


if __name__ == "__main__":
    main()
