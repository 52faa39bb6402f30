# The atom specification: what the runway corner task requires of the model's internal
# representation, stated in terms of the concepts the data carries (docs/concept-maps.md)
# and measured by the `concepts` stage (docs/method.md, "Concept labels"). Each requirement
# becomes checks of the claim that names this file in claims.yaml (CLM-SPEC), evaluated by
# the policy like every other check; the schema is in docs/method.md, "Atom specification".
# The thresholds are project requirements: the source paper names a formal specification
# of this kind as future work and gives no figure for it.
specification:
  title: Atoms the runway corner task needs
  item: concepts.labels
requirements:
  - id: AS-1
    statement: >-
      Each of the runway corners, the edge lines and the threshold bars is represented by at
      least one contentful atom whose activations overlap it with an IoU of at least 0.10.
    represented: [corners, edge_lines, threshold_bars]
    min_iou: 0.10
  - id: AS-2
    statement: >-
      Atoms grounded in runway concepts (the surface, its markings and its corners) carry at
      least half of the head's reliance score.
    reliance_share: runway
    min_share: 0.50
  - id: AS-3
    statement: >-
      No atom grounded in a style-only concept (clouds) or in an artifact shared by all
      domains is among the 10 atoms whose removal costs the most keypoint accuracy, of those
      the ablation stage measures (the most relied-on atoms and random controls); not
      evaluated where the data shows no such concept.
    top_causal: 10
    max_style_atoms: 0
