"""Photographs the dashboard in headless Chromium once its charts have data: docs/screenshot.sh.

Usage: screenshot.py --url http://HOST:PORT/#token=T --wait SECONDS --out FILE.png
"""
import argparse
import time

from selenium import webdriver
from selenium.webdriver.chrome.service import Service


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--url", required=True)
    ap.add_argument("--wait", type=float, default=40)
    ap.add_argument("--out", required=True)
    a = ap.parse_args()
    o = webdriver.ChromeOptions()
    o.binary_location = "/usr/bin/chromium"
    for arg in ["--headless=new", "--no-sandbox", "--disable-dev-shm-usage", "--disable-gpu", "--window-size=1400,1500", "--hide-scrollbars"]:
        o.add_argument(arg)
    d = webdriver.Chrome(service=Service("/usr/bin/chromedriver"), options=o)
    try:
        d.get(a.url)
        time.sleep(a.wait)
        d.save_screenshot(a.out)
    finally:
        d.quit()
    print(f"wrote {a.out}")


if __name__ == "__main__":
    main()
