# Objective catalogue: EASA Artificial Intelligence Concept Paper, Issue 02
# ("Guidance for Level 1 & 2 machine learning applications", March 2024).
#
# Ids follow that issue's numbering. The topics are the project's own one-line
# paraphrases, not the guidance's wording; read the source document for the
# authoritative text. `anticipated: true` marks objectives the source paper cites as
# expected to be reworded in forthcoming rulemaking (NPA 2025-07).
# Another catalogue (another issue of the guidance, a company's own) can be used by
# pointing `trace.catalogue` in the config at a file of this shape.
catalogue:
  id: easa-ai-cp-issue02
  title: EASA AI Concept Paper Issue 02 - Level 1 & 2 machine learning applications
  issue: "02"
  date: "2024-03"
  source: EASA Artificial Intelligence Concept Paper Issue 02 (March 2024)

# W-shaped learning-assurance phases, in order, plus the cross-cutting families.
phases:
  - requirements & architecture
  - data management
  - learning process management
  - training
  - learning process verification
  - data verification
  - implementation
  - inference model verification
  - requirements verification
  - explainability
  - human factors
  - configuration & quality management
  - information security

objectives:
  # --- learning assurance: requirements and architecture (DA)
  - {id: DA-02, family: DA, phase: requirements & architecture, anticipated: false,
     topic: "Requirements are allocated to the ML constituent, including ODD monitoring and out-of-distribution detection."}
  - {id: DA-03, family: DA, phase: requirements & architecture, anticipated: false,
     topic: "The ML-constituent ODD parameters are defined and traced to the operational domain of the system."}
  - {id: DA-10, family: DA, phase: requirements verification, anticipated: false,
     topic: "The requirements allocated to the ML constituent are verified on the integrated system."}
  # --- data management (DM)
  - {id: DM-01, family: DM, phase: data management, anticipated: false,
     topic: "Data are collected to cover the ODD and meet stated data-quality requirements."}
  - {id: DM-02-SL, family: DM, phase: data management, anticipated: false,
     topic: "Labels (annotations) meet their accuracy and consistency requirements (supervised learning)."}
  - {id: DM-04, family: DM, phase: data management, anticipated: false,
     topic: "Data pre-processing steps are defined, justified and reproducible."}
  - {id: DM-06, family: DM, phase: data management, anticipated: false,
     topic: "Training, validation and test sets are split so that they stay independent of each other."}
  - {id: DM-07, family: DM, phase: data management, anticipated: false,
     topic: "The data sets are verified against the data-management requirements."}
  - {id: DM-08, family: DM, phase: data verification, anticipated: false,
     topic: "The data used for the final verification are checked for completeness and representativeness."}
  # --- learning process management (LM-01..03)
  - {id: LM-01, family: LM, phase: learning process management, anticipated: false,
     topic: "The model architecture is described and its choice justified."}
  - {id: LM-02, family: LM, phase: learning process management, anticipated: false,
     topic: "Training requirements are captured: loss, optimiser, hyper-parameters and initialisation."}
  # --- training (LM-04..08)
  - {id: LM-05, family: LM, phase: training, anticipated: false,
     topic: "Training results are documented, including performance on the training data."}
  - {id: LM-07-SL, family: LM, phase: training, anticipated: false,
     topic: "Bias-variance behaviour is assessed and the training is reproducible."}
  # --- learning process verification (LM-09..16)
  - {id: LM-09, family: LM, phase: learning process verification, anticipated: false,
     topic: "Performance is measured on an independent test set against the stated metrics."}
  - {id: LM-11, family: LM, phase: learning process verification, anticipated: false,
     topic: "The learning algorithm is stable: retraining (other seeds) gives consistent models."}
  - {id: LM-12, family: LM, phase: learning process verification, anticipated: false,
     topic: "The trained model performs consistently across the ODD (per-condition stability)."}
  - {id: LM-13, family: LM, phase: learning process verification, anticipated: false,
     topic: "The trained model is robust to adverse and perturbed inputs."}
  - {id: LM-15, family: LM, phase: learning process verification, anticipated: false,
     topic: "The resulting trained model is fully described (structure, parameters, behaviour)."}
  # --- inference model verification (IMP-08..12)
  - {id: IMP-08, family: IMP, phase: inference model verification, anticipated: false,
     topic: "The inference model's performance is verified on the target implementation."}
  - {id: IMP-09, family: IMP, phase: inference model verification, anticipated: false,
     topic: "The inference model's stability is verified."}
  - {id: IMP-10, family: IMP, phase: inference model verification, anticipated: false,
     topic: "The inference model's robustness is verified."}
  # --- explainability (EXP)
  - {id: EXP-01, family: EXP, phase: explainability, anticipated: false,
     topic: "The stakeholders of development-time explanations are identified."}
  - {id: EXP-02, family: EXP, phase: explainability, anticipated: false,
     topic: "The explanation needs of those stakeholders are captured."}
  - {id: EXP-03, family: EXP, phase: explainability, anticipated: false,
     topic: "Development-time explainability methods are chosen and applied to the model."}
  - {id: EXP-04, family: EXP, phase: explainability, anticipated: false,
     topic: "An indication of confidence accompanies the model's outputs."}
  - {id: EXP-05, family: EXP, phase: explainability, anticipated: true,
     topic: "Inputs are monitored at run time to stay inside the operating boundaries (parameter ranges and distribution) where performance is guaranteed."}
  - {id: EXP-06, family: EXP, phase: explainability, anticipated: true,
     topic: "Outputs are monitored at run time to stay inside the operational performance boundaries."}
  - {id: EXP-07, family: EXP, phase: explainability, anticipated: true,
     topic: "Output confidence is monitored at run time to stay at or above the specified level."}
  - {id: EXP-08, family: EXP, phase: explainability, anticipated: false,
     topic: "Monitor outputs are recorded for later analysis."}
  - {id: EXP-09, family: EXP, phase: explainability, anticipated: false,
     topic: "Recorded monitor data are protected and retrievable."}
  # --- human factors (HF)
  - {id: HF-01, family: HF, phase: human factors, anticipated: false,
     topic: "The AI-based system builds its own representation of the situation."}
  - {id: HF-03, family: HF, phase: human factors, anticipated: false,
     topic: "The AI-based system supports situation awareness shared with the end user."}
  - {id: HF-05, family: HF, phase: human factors, anticipated: true,
     topic: "The system's situation representation is monitored (read here as the runtime monitor the model's representation feeds)."}
  # --- configuration management, quality assurance (CM, QA)
  - {id: CM-01, family: CM, phase: configuration & quality management, anticipated: false,
     topic: "Configuration management covers data, models, code and tools (identified by version and hash)."}
  - {id: QA-01, family: QA, phase: configuration & quality management, anticipated: false,
     topic: "Process assurance shows that the planned learning-assurance process was followed."}
  # --- tool qualification (TQ): the project's own objective, not one of the guidance's.
  # Inspired by DO-330 (tool qualification); citing it is no claim of DO-330 compliance.
  - {id: TQ-01, family: TQ, phase: configuration & quality management, anticipated: false,
     source: "project (inspired by RTCA DO-330, Software Tool Qualification Considerations; no claim of compliance)",
     topic: "The analysis tools whose output is not checked by hand are verified on planted ground truth."}
  # --- information security (IS)
  - {id: IS-01, family: IS, phase: information security, anticipated: false,
     topic: "AI-specific security risks (e.g. data poisoning, model tampering) are identified."}
  - {id: IS-02, family: IS, phase: information security, anticipated: false,
     topic: "Mitigations for the identified AI-specific security risks are in place."}
  - {id: IS-03, family: IS, phase: information security, anticipated: false,
     topic: "The effectiveness of the security mitigations is verified."}
