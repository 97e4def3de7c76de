"""The dashboard over HTTPS in headless Chromium, which trusts exactly the test's server key (its
SPKI hash, `--ignore-certificate-errors-spki-list`) and nothing else: the page loads, its heat map
and live cards render, and the JSON API answers under TLS. With another key's hash the page does
not load.

Usage: dashboard_https.py --url https://localhost:PORT/#token=T --spki BASE64 --other-spki BASE64
"""
import argparse
import sys

from selenium.common.exceptions import TimeoutException, WebDriverException
from selenium.webdriver.common.by import By
from selenium.webdriver.support import expected_conditions as EC
from selenium.webdriver.support.ui import WebDriverWait

from dashboard import chromium


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--url", required=True)
    ap.add_argument("--spki", required=True)
    ap.add_argument("--other-spki", required=True)
    a = ap.parse_args()
    d = chromium([f"--ignore-certificate-errors-spki-list={a.spki}"])
    try:
        d.get(a.url)
        wait = WebDriverWait(d, 30)
        wait.until(EC.presence_of_element_located((By.CSS_SELECTOR, "#heatmap td.cell")))
        wait.until(lambda drv: len(drv.find_elements(By.CSS_SELECTOR, "#cards .card")) == 3)
        scheme = d.execute_script("return location.protocol")
        if scheme != "https:":
            sys.exit(f"FAILED: the page is on {scheme}")
        print(f"https dashboard: {len(d.find_elements(By.CSS_SELECTOR, '#heatmap td.cell'))} cells, 3 cards")
    finally:
        d.quit()
    d = chromium([f"--ignore-certificate-errors-spki-list={a.other_spki}"])
    try:
        d.set_page_load_timeout(15)
        try:
            d.get(a.url)
            WebDriverWait(d, 5).until(EC.presence_of_element_located((By.CSS_SELECTOR, "#heatmap td.cell")))
            sys.exit("FAILED: the page loaded with another key's hash trusted")
        except (TimeoutException, WebDriverException):
            print("another key: refused")
    finally:
        d.quit()


if __name__ == "__main__":
    main()
