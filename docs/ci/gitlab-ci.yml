# Example GitLab CI job for a project that produces its evidence with `evidence`
# (copy into .gitlab-ci.yml and adapt CONFIG / paths). It installs the tool, runs
# the pipeline, gates the bundle, keeps junit.xml (shown in the merge request's
# test report) and the dossier as artifacts, and posts `evidence summary --md` as
# a merge-request comment. See docs/bundle-format.md for what each file is.
#
# The comment needs a project access token with the `api` scope in the CI/CD
# variable EVIDENCE_BOT_TOKEN (masked); without it the summary is only printed.

evidence:
  image: python:3.11-bookworm
  stage: test
  timeout: 1h
  variables:
    CONFIG: configs/demo.yaml
    OUT: runs/ci
  before_script:
    - apt-get update -qq && apt-get install -y -qq libpango-1.0-0 libpangoft2-1.0-0 curl jq
    - make install
  script:
    - .venv/bin/evidence run "$CONFIG" --out "$OUT" --force
    # gate exits 1 when an error-severity check fails; remember it, post the summary, then fail
    - .venv/bin/evidence gate "$OUT/bundle" || GATE=$?
    - .venv/bin/evidence verify "$OUT/bundle"
    - .venv/bin/evidence verify "$OUT/bundle/dossier.pdf"
    - .venv/bin/evidence summary "$OUT/bundle" --md --dossier-url "$CI_JOB_URL/artifacts/file/$OUT/bundle/dossier.html" > summary.md
    - .venv/bin/evidence summary "$OUT/bundle"
    - |
      if [ -n "${CI_MERGE_REQUEST_IID:-}" ] && [ -n "${EVIDENCE_BOT_TOKEN:-}" ]; then
        jq -n --rawfile body summary.md '{body: $body}' |
          curl --fail -sS -X POST -H "PRIVATE-TOKEN: $EVIDENCE_BOT_TOKEN" -H "Content-Type: application/json" \
            --data @- "$CI_API_V4_URL/projects/$CI_PROJECT_ID/merge_requests/$CI_MERGE_REQUEST_IID/notes" >/dev/null
      fi
    - exit "${GATE:-0}"
  artifacts:
    when: always
    expire_in: 90 days
    paths:
      - $OUT/bundle/dossier.html
      - $OUT/bundle/dossier.pdf
      - $OUT/bundle/junit.xml
      - $OUT/bundle/manifest.json
      - summary.md
    reports:
      junit: $OUT/bundle/junit.xml
  rules:
    - if: $CI_PIPELINE_SOURCE == "merge_request_event"
    - if: $CI_COMMIT_BRANCH == $CI_DEFAULT_BRANCH
