# The project's assurance argument: one top goal, supported by claims. Each claim names
# the objectives it supports (ids from the objective catalogue), the evidence items that
# support it (item ids, stable across runs and seeds) and its default gate checks
# (same shape as a gate policy). Thresholds are the source paper's figures where it
# has them; `source` says where each one comes from. This file (or a gate policy) is the
# only place a threshold is stated: runners report measurements, and every verdict and its
# sentence in the dossier, `summary`, `gate` and `argument` is worded from these checks
# (evidence/assurance/verdicts.py), so editing a threshold here changes all of them.
# `control` names the metric, measured in the same run, that a number is read against
# (what it would be by chance or by a simple baseline); the verdict's sentence quotes it.
goal:
  id: G-1
  statement: >-
    The runway keypoint network is fit for use as the perception constituent of a
    vision-based landing aid inside its ODD: it is accurate, its internal representation
    is understood, it relies on runway content rather than rendering style, and inputs
    outside its scope are detected at run time.

claims:
  # First on purpose: a reviewer sees that the instruments were calibrated before reading
  # any measurement they made. These checks are the acceptance criteria of the
  # qualification stage: it reports the recovery metrics (CRITERIA in
  # evidence/runners/qualification.py, each with its direction) and states no threshold.
  - id: CLM-TQ
    title: The analysis instruments are calibrated on planted ground truth
    statement: >-
      Every analysis whose output is not checked by hand (K-SVD, the content/style
      split, the reliance score, the OOMS fit, the AUROC) recovers a planted answer in
      the same run, before its measurements on the model are read.
    objectives: [TQ-01]
    evidence: [qualification.summary]
    checks:
      - metric: qualification.summary.ksvd_atoms_recovered
        ">=": 0.9
        source: project requirement (tool qualification)
      - metric: qualification.summary.ksvd_ve_gap
        "<=": 0.02
        source: project requirement (tool qualification)
      - metric: qualification.summary.cv_precision
        ">=": 0.9
        source: project requirement (tool qualification)
      - metric: qualification.summary.cv_recall
        ">=": 0.9
        source: project requirement (tool qualification)
      - metric: qualification.summary.reliance_spearman
        ">=": 0.9
        source: project requirement (tool qualification)
      - metric: qualification.summary.ooms_support_precision
        ">=": 0.9
        source: project requirement (tool qualification)
      - metric: qualification.summary.ooms_support_recall
        ">=": 0.9
        source: project requirement (tool qualification)
      - metric: qualification.summary.ooms_kkt_violation
        "<=": 1.0e-6
        source: project requirement (tool qualification)
      - metric: qualification.summary.ooms_success
        ">=": 1
        source: project requirement (tool qualification)
      - metric: qualification.summary.auroc_abs_diff
        "<=": 1.0e-9
        source: project requirement (tool qualification)
      - metric: qualification.summary.reliance_max_rel_error
        "<=": 1.0e-9
        source: project requirement (tool qualification, the score's scale, which no rank criterion sees)
      # the median CV rule calls about half of the active atoms contentful whatever the true
      # share: on planted problems with 25% and 75% invariant atoms it cannot reach 0.9, and
      # the dossier shows that limitation as warnings rather than hiding it
      - metric: qualification.summary.cv_precision_invariant25
        ">=": 0.9
        severity: warning
        source: project requirement (tool qualification, unequal class proportions)
      - metric: qualification.summary.cv_recall_invariant25
        ">=": 0.9
        severity: warning
        source: project requirement (tool qualification, unequal class proportions)
      - metric: qualification.summary.cv_precision_invariant75
        ">=": 0.9
        severity: warning
        source: project requirement (tool qualification, unequal class proportions)
      - metric: qualification.summary.cv_recall_invariant75
        ">=": 0.9
        severity: warning
        source: project requirement (tool qualification, unequal class proportions)
      # a planted problem qualifies an analysis only if a wrong analysis fails on it: a
      # warning when one does not, since the criterion above it could not have failed
      - metric: qualification.summary.cv_precision_std_rule
        "<=": 0.9
        severity: warning
        source: project requirement (tool qualification, a split on the std alone is rejected)
      - metric: qualification.summary.cv_precision_maxmin_rule
        "<=": 0.9
        severity: warning
        source: project requirement (tool qualification, a split on max/min is rejected)
      - metric: qualification.summary.reliance_spearman_headless
        "<=": 0.9
        severity: warning
        source: project requirement (tool qualification, a score that ignores the head is rejected)
      - metric: qualification.summary.ooms_support_precision_unconstrained
        "<=": 0.9
        severity: warning
        source: project requirement (tool qualification, a fit without sign constraints is rejected)

  - id: CLM-DATA
    title: Data are representative, correctly labelled and independently split
    statement: >-
      The data cover the ODD in four visual domains, labels are consistent with the
      runway geometry, and no airport or approach scenario is shared between the
      training and test splits.
    objectives: [DM-01, DM-02-SL, DM-04, DM-06, DA-03]
    evidence: [data.composition, data.split_independence, data.labels, data.crops, data.samples]
    checks:
      - metric: data.split_independence.airports_shared_train_test
        "<=": 0
        source: DM-06 (independent splits)
      - metric: data.split_independence.scenarios_shared_train_test
        "<=": 0
        source: DM-06 (independent splits)

  - id: CLM-KP
    title: Keypoint accuracy
    statement: >-
      The model locates the four runway corners accurately on unseen airports, far
      better than a constant (mean-keypoint) predictor.
    objectives: [LM-01, LM-02, LM-05, LM-09, LM-15]
    evidence: [training.accuracy, training.curve, training.per_domain, training.model, training.config]
    checks:
      - metric: training.accuracy.median_ratio_to_baseline
        "<=": 0.30
        source: project requirement (test median at most 30% of the mean-predictor error)

  - id: CLM-DICT
    title: The sparse dictionary faithfully represents the embeddings
    statement: >-
      A K-SVD dictionary with k non-zeros per code explains most of the variance of
      held-out CLS and patch embeddings, so that analyses on its atoms speak for the model.
    objectives: [EXP-01, EXP-02, EXP-03, HF-01]
    evidence: [ksvd.fit, codes.summary, embeddings.pool]
    checks:
      - metric: ksvd.fit.variance_explained
        ">=": 0.90
        source: paper (VE > 0.90)
        control: ksvd.fit.ve_pca_k
      # the absolute VE alone cannot fail at this embedding size: rank-k PCA on the same
      # held-out tokens is the baseline, and the dictionary must explain most of what it leaves
      - metric: ksvd.fit.ve_gain_over_pca
        ">=": 0.5
        source: >-
          project requirement (the dictionary explains at least half of the variance that
          rank-k PCA, fitted on the same training tokens, leaves unexplained)
      - metric: ksvd.fit.ve_min_domain
        ">=": 0.90
        source: paper (VE > 0.90), required of every domain's held-out tokens
      - metric: codes.summary.ve_min_odd_band
        ">=": 0.90
        severity: warning
        source: project requirement (VE > 0.90 in every ODD distance band of the coded split)

  - id: CLM-CS
    title: Atoms separate into content and style
    statement: >-
      Atoms split by their cross-domain coefficient of variation into contentful
      (domain-invariant) and stylistic (domain-specific) atoms, and the split is stable.
    objectives: [EXP-03, HF-01, LM-12]
    evidence: [content_style.split, gallery.atoms]
    checks:
      - metric: content_style.split.stable_fraction
        ">=": 0.80
        severity: warning
        source: project requirement
      - metric: content_style.split.lodo_stable_fraction
        ">=": 0.80
        severity: warning
        source: >-
          project requirement (an atom's class must not rest on one domain: the share of atoms
          keeping their class whichever domain is left out)

  - id: CLM-REL
    title: The keypoint head relies on content atoms
    statement: >-
      Most of the head's reliance score falls on contentful atoms, so predictions are
      driven by runway content rather than by the visual domain.
    objectives: [EXP-03, HF-01, LM-12, LM-13]
    evidence: [reliance.split, ablation.reliance, ablation.atoms]
    checks:
      - metric: reliance.split.content_share
        ">=": 0.75
        source: paper (content share 0.82 +- 0.05)
        control: reliance.split.content_share_null_mean
      - metric: ablation.reliance.rel_mae_content
        "<=": 0.10
        source: >-
          project requirement (ablation: the head fed only the contentful atoms' reconstruction
          stays within 10% of its MAE on the full reconstruction)
        control: ablation.reliance.rel_mae_random_q50
      - metric: ablation.reliance.rel_mae_style
        ">=": 0.10
        source: >-
          project requirement (ablation: fed only the stylistic atoms' reconstruction, the head
          loses at least 10% of its accuracy; otherwise the ablation does not single out content)
        control: ablation.reliance.rel_mae_random_style_size_q50
      # the controls: a share or an ablation result means something only against what
      # random class labels of the same sizes give, measured in the same run
      - metric: reliance.split.content_share_p
        "<=": 0.05
        source: >-
          project requirement (the content share exceeds what random class labels of the same
          sizes give: one-sided permutation test)
      - metric: ablation.reliance.content_only_percentile
        "<=": 5
        source: >-
          project requirement (ablation control: the contentful atoms alone lose less accuracy
          than 95% of random atom subsets of their size)
      - metric: ablation.reliance.style_only_percentile
        ">=": 95
        source: >-
          project requirement (ablation control: the stylistic atoms alone lose more accuracy
          than 95% of random atom subsets of their size)
      # the score is a proxy: removing each atom from the codes measures its causal effect
      - metric: ablation.atoms.effect_spearman_with_score
        ">=": 0.5
        source: >-
          project requirement (the reliance score ranks atoms as their removal from the codes
          changes the keypoint error, over the most relied-on and random atoms)
      - metric: ablation.atoms.effect_top_atom_ci_low
        ">": 0
        severity: warning
        source: project requirement (removing the most relied-on atom measurably costs accuracy)
        control: ablation.atoms.effect_median_random_px

  - id: CLM-SPEC
    title: The representation meets the atom specification
    statement: >-
      The atoms the task needs exist and carry the head's decisions: the runway's corners,
      edge lines and threshold bars each have a contentful atom grounded in them, atoms
      grounded in runway concepts carry most of the reliance, and no style-only atom is
      among those whose removal costs the most accuracy.
    objectives: [EXP-03, HF-01, LM-15]
    evidence: [concepts.labels, ablation.atoms]
    # the checks of this claim are the requirements of the specification (one file,
    # carried in a bundle as trace/atom_spec.yaml)
    spec: builtin:atom_spec.yaml

  - id: CLM-OOMS
    title: Out-of-model-scope inputs are detected at run time
    statement: >-
      A sparse, sign-constrained monitor over atom activations separates in-scope
      (runway in view) from out-of-scope crops with high AUROC using few atoms, and the
      atoms it selects are enriched in contentful ones beyond their base rate.
    objectives: [EXP-05, EXP-06, EXP-07, HF-03, HF-05, DA-02, IMP-08]
    evidence: [ooms.frontier, ooms.comparison, ooms.monitor]
    checks:
      - metric: ooms.frontier.auroc_at_lambda_ref
        ">=": 0.95
        source: paper (AUROC 0.96 +- 0.01 at lambda = 300)
        control: ooms.comparison.auroc_mahalanobis
      - metric: ooms.frontier.content_enrichment_p_at_lambda_ref
        "<=": 0.05
        source: >-
          paper (78% +- 8% of the atoms selected at the reference penalty are contentful,
          against a base rate of 50%): one-sided hypergeometric test against the base rate
      - metric: ooms.monitor.n_selected
        ">=": 1
        source: project requirement (an exported monitor tests at least one atom)

  - id: CLM-SEED
    title: Evidence is stable across retraining seeds
    statement: >-
      Accuracy, dictionary quality, content share and monitor AUROC vary little when
      the model is retrained with other seeds.
    objectives: [LM-11, LM-07-SL, IMP-09]
    evidence: [seeds.stability]
    checks:
      - metric: seeds.stability.content_share_std
        "<=": 0.05
        severity: warning
        source: paper (std 0.05 over 5 seeds)

  - id: CLM-CM
    title: Evidence is configuration-managed and reproducible
    statement: >-
      Every number in this dossier is tied to a hashed configuration, hashed inputs,
      recorded seeds and software versions, so it can be regenerated.
    objectives: [CM-01, QA-01, LM-07-SL]
    evidence: [provenance.environment, provenance.config]
    checks:
      - metric: provenance.environment.unhashed_inputs
        "<=": 0
        source: project requirement (every declared input hashed)
