# Example GitHub Actions workflow for a project that produces its evidence with
# `evidence` (copy to .github/workflows/evidence.yml and adapt CONFIG / paths).
# It installs the tool, runs the pipeline, gates the bundle, uploads junit.xml and
# the dossier, and posts `evidence summary --md` as the job summary and as a
# pull-request comment. See docs/bundle-format.md for what each file is.
name: evidence

on:
  pull_request:
  push:
    branches: [main]

permissions:
  contents: read
  pull-requests: write   # for the summary comment on pull requests

env:
  CONFIG: configs/demo.yaml
  OUT: runs/ci

jobs:
  evidence:
    runs-on: ubuntu-latest
    timeout-minutes: 60
    steps:
      - uses: actions/checkout@v4

      - uses: actions/setup-python@v5
        with:
          python-version: "3.11"

      - name: Install (WeasyPrint needs Pango)
        run: |
          sudo apt-get update -qq
          sudo apt-get install -y -qq libpango-1.0-0 libpangoft2-1.0-0
          make install

      - name: Run the pipeline (builds and renders the bundle)
        run: .venv/bin/evidence run "$CONFIG" --out "$OUT" --force

      - name: Gate (exit 1 when an error-severity check fails)
        id: gate
        run: .venv/bin/evidence gate "$OUT/bundle"

      - name: Verify the bundle and the PDF's attached evidence
        if: always()
        run: |
          .venv/bin/evidence verify "$OUT/bundle"
          .venv/bin/evidence verify "$OUT/bundle/dossier.pdf"

      - name: Summary (job summary and pull-request comment)
        if: always()
        run: |
          .venv/bin/evidence summary "$OUT/bundle" --md \
            --dossier-url "${{ github.server_url }}/${{ github.repository }}/actions/runs/${{ github.run_id }}" \
            > summary.md
          cat summary.md >> "$GITHUB_STEP_SUMMARY"

      - name: Comment on the pull request
        if: always() && github.event_name == 'pull_request'
        env:
          GH_TOKEN: ${{ github.token }}
        run: gh pr comment "${{ github.event.pull_request.number }}" --body-file summary.md

      - name: Upload the JUnit report, the dossier and the bundle
        if: always()
        uses: actions/upload-artifact@v4
        with:
          name: evidence-dossier
          path: |
            ${{ env.OUT }}/bundle/junit.xml
            ${{ env.OUT }}/bundle/dossier.html
            ${{ env.OUT }}/bundle/dossier.pdf
            ${{ env.OUT }}/bundle/manifest.json

      - name: Publish the JUnit report as test results
        if: always()
        uses: mikepenz/action-junit-report@v4
        with:
          report_paths: ${{ env.OUT }}/bundle/junit.xml
