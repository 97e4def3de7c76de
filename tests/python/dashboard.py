"""Loads the dashboard in headless Chromium (Debian's chromium + chromium-driver, via selenium),
checks that the lookup table renders as a heat map, edits a cell through the page, and checks
over gRPC (stubs generated from proto/) that the daemon now holds the edit. Saves a screenshot.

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
from selenium.webdriver.common.by import By
from selenium.webdriver.support import expected_conditions as EC
from selenium.webdriver.support.ui import Select, WebDriverWait

sys.path.insert(0, str(Path(__file__).resolve().parent))
from grpc_client import expect, generate  # noqa: E402


def chromium():
    o = webdriver.ChromeOptions()
    o.binary_location = "/usr/bin/chromium"
    for a in ["--headless=new", "--no-sandbox", "--disable-dev-shm-usage", "--disable-gpu", "--window-size=1400,1000"]:
        o.add_argument(a)
    return webdriver.Chrome(service=Service("/usr/bin/chromedriver"), options=o)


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
        # Sparklines appear once the loop has measured frames.
        wait.until(lambda drv: len(drv.find_elements(By.CSS_SELECTOR, "#sparklines .spark")) >= 3)

        d.find_element(By.CSS_SELECTOR, '#heatmap td.cell[data-context="12"]').click()
        wait.until(EC.visibility_of_element_located((By.ID, "editor")))
        Select(d.find_element(By.ID, "ed-arm")).select_by_value(str(target_arm))
        d.find_element(By.ID, "ed-value").send_keys("0.61")
        d.find_element(By.ID, "ed-set").click()
        wait.until(EC.text_to_be_present_in_element((By.ID, "status"), "set cell 12: done"))
        wait.until(lambda drv: "consolidated" in drv.find_element(By.CSS_SELECTOR, '#heatmap td.cell[data-context="12"]').get_attribute("class"))
        cell = d.find_element(By.CSS_SELECTOR, '#heatmap td.cell[data-context="12"]')
        expect(f"arm {target_arm}" in cell.text and "0.610" in cell.text, f"cell 12 shows the edit: {cell.text!r}")
        Path(a.screenshot).parent.mkdir(parents=True, exist_ok=True)
        d.save_screenshot(a.screenshot)

        # Without the token, the page's mutation is refused and says so.
        d.execute_script("localStorage.removeItem('ati-token')")
        d.get(f"http://{a.http}/")
        wait.until(EC.presence_of_element_located((By.CSS_SELECTOR, "#heatmap td.cell")))
        d.find_element(By.ID, "consolidate").click()
        wait.until(EC.text_to_be_present_in_element((By.ID, "status"), "consolidate: missing"))
    finally:
        d.quit()

    after = policy.GetTable(pb.TableRequest(modality="camera"), timeout=5).cells[12]
    expect(after.consolidated and after.arm == target_arm and abs(after.value - 0.61) < 1e-9, f"gRPC sees the edit: {after}")
    print(f"cell 12: arm {before.arm} -> {after.arm}, value {after.value}; screenshot {a.screenshot}")


if __name__ == "__main__":
    main()
