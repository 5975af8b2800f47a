# Nightly regression for users who host imgpipe on GitHub (CI in this repository runs .ci/run).
# On every supported Python: installs the package (pinned by constraints.txt on the Python it
# was frozen with), runs the tests (including the headless-Chrome report test), then
# `imgpipe regress --junit` on the committed fixtures, even when the tests failed. Fails the
# run on any regression beyond the tolerances in fixtures/workspace/truth.json. The JUnit
# results of every version are published as one check. Runs every night and on demand.
name: nightly

on:
  schedule:
    - cron: "17 2 * * *" # 02:17 UTC every day
  workflow_dispatch:

permissions:
  contents: read

concurrency:
  group: nightly-${{ github.ref }}
  cancel-in-progress: true

jobs:
  regress:
    name: regress (Python ${{ matrix.python }})
    runs-on: ubuntu-24.04
    timeout-minutes: 45
    strategy:
      fail-fast: false
      matrix:
        # requires-python is >=3.11; ur-rtde (the [robot] extra) has no wheels for 3.13 yet.
        python: ["3.11", "3.12"]
    steps:
      - uses: actions/checkout@v4

      - uses: actions/setup-python@v5
        with:
          python-version: ${{ matrix.python }}
          cache: pip

      - name: Browser for the report test
        # GitHub's Ubuntu images ship Google Chrome; the test looks for chromium, then google-chrome.
        run: |
          (google-chrome --version || chromium --version) 2>/dev/null || echo "no browser: the browser test will be skipped"

      - name: Install
        run: |
          python -m pip install --upgrade pip
          python -m pip install -c constraints.txt -e ".[dev]"

      - name: Test
        run: python -m pytest -q --junitxml=test-results/pytest.xml

      - name: Regression on the committed fixtures
        if: ${{ !cancelled() }}
        run: imgpipe regress fixtures --junit test-results/regress.xml --out regress-run

      - name: Upload results
        if: ${{ !cancelled() }}
        uses: actions/upload-artifact@v4
        with:
          name: nightly-results-py${{ matrix.python }}
          path: |
            test-results/
            regress-run/workspace/dataset/
          if-no-files-found: ignore
          retention-days: 30

  publish:
    name: publish test results
    needs: regress
    if: ${{ !cancelled() }}
    runs-on: ubuntu-24.04
    permissions:
      contents: read
      checks: write # the check run with the results
    steps:
      - uses: actions/download-artifact@v4
        with:
          pattern: nightly-results-py*
          path: artifacts

      - name: Publish JUnit results
        uses: EnricoMi/publish-unit-test-result-action@v2
        with:
          files: artifacts/**/*.xml
          check_name: nightly test results
          comment_mode: off # scheduled runs have no pull request
