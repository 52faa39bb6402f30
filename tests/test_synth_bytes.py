"""Byte-exact output of the procedural generator at a fixed seed (evidence.data.synth).

The generator promises the same bytes for the same arguments. This test pins that
promise to recorded sha256 digests of every file ``generate_dataset`` writes (the
three CSVs, ``synth_summary.json``, every PNG, every concept map and ``concept_maps.json``) for a small dataset, plus the
target-runway masks of ``render_item``, so a refactoring of the generator that
changes any pixel, label digit or mask bit fails here.

The digests were recorded from the generator as it was before it was split into
modules, and re-recorded (after a look at the images) when the runway designators
were first painted. They also depend on the numpy and OpenCV builds (texture synthesis,
resampling, PNG/JPEG codecs): after a deliberate change of the generator or of
those dependencies, check the images by eye and re-record the literals.
"""

import hashlib
from pathlib import Path

import pytest

from evidence.data.synth import generate_dataset, plan_dataset, render_item

N, SEED, SIZE = 6, 5, (128, 96)

FILES = {
    "images/test/arcgis/757c26a8-d8d6-419a-8f71-a04d8093ef40.png":
        "85e52c3a75890c39b03f8cb9ff72a939e2f60d0208d7ff93780eb87ad140bbeb",
    "images/test/bingmaps/91ba524c-832d-4503-ab0a-b882d4f5f776.png":
        "615dd9b1dce4deba126a8f8a2b9fa52b557cd0b6307f8807f30f542b8e6f0bd0",
    "images/test/ges/9c789ec6-476f-4438-b6e4-60c58c2ea175.png":
        "c786119448a18f2cac6f3d15d2aa904fd2c0d80696ac1c64d53b39ade2390ecb",
    "images/test/xplane/69420fa2-9987-488a-900c-dd19da1b80f0.png":
        "16da38ad9b822784c6e3d105a033048c6720664b6cb704a11bcb12c27fce5674",
    "images/train/arcgis/07e169c7-d290-41be-9c53-34f5dd9326cd.png":
        "f21c6b4e78955f856305bb56fd7242cfdc29fc533360515330296027637963f7",
    "images/train/arcgis/4f7101a8-22bf-4095-a792-aaacf2981411.png":
        "e73aa3720d3b7b5bdc2d90d26b74c5198c4f888ce1ec791d2e004065908f99e1",
    "images/train/arcgis/61762265-b298-4aed-be5c-a949e4572efb.png":
        "249aa57c04cbb071c9e263b62e4eb5317030f01ea54ee9a57aaee650b609e04e",
    "images/train/arcgis/b91897b5-1100-4874-9492-5155a09ef41b.png":
        "0ce0f48d0377915a11d8af6a1227b37fa8631ce40a3921f42e99efad2be408d9",
    "images/train/bingmaps/33305c21-aeea-4d97-85bd-ac74f9055d04.png":
        "76cc5d80ae8b3464924a6527aa1d2d1affa60773e9a6e74a17a9500cde9df718",
    "images/train/bingmaps/7b2017ca-5c38-4f69-9729-19cee6053b32.png":
        "0547c609cfefb72d12b58da975a5722e63625e2c52033b842195e21e2b0de6af",
    "images/train/bingmaps/97079b16-74d4-44fb-8f88-7d79994b707b.png":
        "20e6fdb88d1fadd2df697face3be3ee59c6e9c7cee57a225349c0a6ef9961a5b",
    "images/train/bingmaps/e90b6d32-5dfc-4341-ad11-b5f35edc0c96.png":
        "5a826c8ba65e26edd5678c0307d322c090532d52f06e7eb27af0d02d24f41fd7",
    "images/train/ges/40ef26f5-a987-42f6-b68d-2e55ce1e3647.png":
        "0a99a8f211fd2894fa4f37b2e01017fa46e6b4f7413cfc98b655f1cccbc0f789",
    "images/train/ges/4fb4298c-1883-4895-a3f1-6f4561ea3189.png":
        "dd2260808cb9a3969229408a8be2fd676a67496a837e834912a47418ab041d8c",
    "images/train/ges/67be3e7f-691d-457c-99da-e9954b1fb927.png":
        "ec4681eef8820d9833bf03c03693c2c2403ece38b780cccab13b21dae7a04086",
    "images/train/ges/94b26be1-7cc1-4a05-ae90-7fe9f2d81ecc.png":
        "a62a91cff42dece21444e7aa4dea6df14ef94723518581d193ced350ef6b0b41",
    "images/train/xplane/12a804f3-530b-4772-abce-fc1fa53e043d.png":
        "3bd13f23753e3eb941ed09a59892bf0b212eeabbea0e2bd52c983047d207f86b",
    "images/train/xplane/48eb4edd-f90f-403c-ab45-471dcee485a4.png":
        "fb9c48878b68e27acb4f0fcebb6fb8123c9cab6fe7cd99836fd791c3c97dadc3",
    "images/train/xplane/825db49c-a25b-4d0b-a8a6-01d011783e1e.png":
        "db6df3ab5f4b19673eb4a72ca391463387fe3c4b821ef3ab737a1534d36c62b3",
    "images/train/xplane/bcbc3966-7505-48bc-93b8-6d9f54fa6375.png":
        "6b51b1cca858c01c133e6c60be4bd9c8905d1ea7135ad7b853c5be50de428bf5",
    "images/val/arcgis/4b651f7b-69e0-4bf9-a135-7966fedebc06.png":
        "254eea8a66186dd1386bba8621bf2e6115f963375e02d608f9884920597a5f9c",
    "images/val/bingmaps/17d83d2f-ce33-4a73-b5f1-b5275e9d7ea5.png":
        "06d23f1ba91116be4889a69d60f2a0b9ad7fd5cba5212e23758620b399bf3496",
    "images/val/ges/3e267628-0747-47a4-b9f5-59460276f520.png":
        "19ad530a6e02fd3d0020309404a23e14b8270da75d174ed2cc2fe35a164e21a6",
    "images/val/xplane/a056c724-400a-4b7a-b8a2-3a0466c77810.png":
        "f554b29286c7c6f75b841af2df0e2982cdfe7a2b2c2f4846b568e299b76bd43b",
    "metadata_synth_test.csv":
        "64de6df8079f4c8696dc1466753df7954819a5cf34a9dd41149d460d16791c16",
    "metadata_synth_train.csv":
        "c7d251e675b24408de4968e69c3df3b7e6e4642bc6ab92ebad2223e205972006",
    "metadata_synth_val.csv":
        "4478fe660d22a31fe9c75ff52f3bd6d0d6339e7f9ecb0313c83097b61394e349",
    "synth_summary.json":
        "6086be7849994c74d3ce5451e3277730854f8a09c7dc77a96f6f968a5e85b4ce",
}
#: the concept maps and their legend (evidence.data.concept_maps), recorded when they were added;
#: the images above did not change with them
CONCEPT_FILES = {
    "concept_maps.json":
        "3702e18ee1a18177ad8143f431de9d5fb43bfeb0f039ef4024642d86d949bec9",
    "concepts/test/arcgis/757c26a8-d8d6-419a-8f71-a04d8093ef40.png":
        "3868ea713e437a033aa1447b9b194c379e2065a865615de751154df6af0db56f",
    "concepts/test/bingmaps/91ba524c-832d-4503-ab0a-b882d4f5f776.png":
        "3868ea713e437a033aa1447b9b194c379e2065a865615de751154df6af0db56f",
    "concepts/test/ges/9c789ec6-476f-4438-b6e4-60c58c2ea175.png":
        "7c700f3224f7ce02ab982716e1de2e193f898390f423deae4f2c042023ab1e9b",
    "concepts/test/xplane/69420fa2-9987-488a-900c-dd19da1b80f0.png":
        "3868ea713e437a033aa1447b9b194c379e2065a865615de751154df6af0db56f",
    "concepts/train/arcgis/07e169c7-d290-41be-9c53-34f5dd9326cd.png":
        "171fff223f1e24fc8105bdc9c286bed9a9dd809397f4bebee6e4847c892a9ced",
    "concepts/train/arcgis/4f7101a8-22bf-4095-a792-aaacf2981411.png":
        "eff56b38015e4c2972cce2ce433a1568f12f75cf306d728d45ba347ec1e4b972",
    "concepts/train/arcgis/61762265-b298-4aed-be5c-a949e4572efb.png":
        "4bd58aaa11ddd46d18588ce9ed5e98fdfabb14bfca6e245be57d85648f969f03",
    "concepts/train/arcgis/b91897b5-1100-4874-9492-5155a09ef41b.png":
        "7680be0160f0276a4da059c30a5d095884d4e5c729213570ff149c1c5ef31424",
    "concepts/train/bingmaps/33305c21-aeea-4d97-85bd-ac74f9055d04.png":
        "171fff223f1e24fc8105bdc9c286bed9a9dd809397f4bebee6e4847c892a9ced",
    "concepts/train/bingmaps/7b2017ca-5c38-4f69-9729-19cee6053b32.png":
        "4bd58aaa11ddd46d18588ce9ed5e98fdfabb14bfca6e245be57d85648f969f03",
    "concepts/train/bingmaps/97079b16-74d4-44fb-8f88-7d79994b707b.png":
        "eff56b38015e4c2972cce2ce433a1568f12f75cf306d728d45ba347ec1e4b972",
    "concepts/train/bingmaps/e90b6d32-5dfc-4341-ad11-b5f35edc0c96.png":
        "7680be0160f0276a4da059c30a5d095884d4e5c729213570ff149c1c5ef31424",
    "concepts/train/ges/40ef26f5-a987-42f6-b68d-2e55ce1e3647.png":
        "a3e374d3e7c25406a3b04b97dc9d87cd781e7f1342e6334ac568c47276814f29",
    "concepts/train/ges/4fb4298c-1883-4895-a3f1-6f4561ea3189.png":
        "3f8adb7c3ac33eead13233ab2d6f1d3cced9a386aca62327b7d5aa9c093f900c",
    "concepts/train/ges/67be3e7f-691d-457c-99da-e9954b1fb927.png":
        "4272f64e7c3d91f5ed3e1f807634005c9c40af6ea029734232e56e4abbeb7ccb",
    "concepts/train/ges/94b26be1-7cc1-4a05-ae90-7fe9f2d81ecc.png":
        "88750b4b0a27e81f050f3e63d6f47fd4e63edb2398d674abb57f15a2ac4268fa",
    "concepts/train/xplane/12a804f3-530b-4772-abce-fc1fa53e043d.png":
        "eff56b38015e4c2972cce2ce433a1568f12f75cf306d728d45ba347ec1e4b972",
    "concepts/train/xplane/48eb4edd-f90f-403c-ab45-471dcee485a4.png":
        "7680be0160f0276a4da059c30a5d095884d4e5c729213570ff149c1c5ef31424",
    "concepts/train/xplane/825db49c-a25b-4d0b-a8a6-01d011783e1e.png":
        "171fff223f1e24fc8105bdc9c286bed9a9dd809397f4bebee6e4847c892a9ced",
    "concepts/train/xplane/bcbc3966-7505-48bc-93b8-6d9f54fa6375.png":
        "4bd58aaa11ddd46d18588ce9ed5e98fdfabb14bfca6e245be57d85648f969f03",
    "concepts/val/arcgis/4b651f7b-69e0-4bf9-a135-7966fedebc06.png":
        "ce58eae2bc0d983be93ee04041348cc45ff6024632daa7a4033d6fef211a1198",
    "concepts/val/bingmaps/17d83d2f-ce33-4a73-b5f1-b5275e9d7ea5.png":
        "ce58eae2bc0d983be93ee04041348cc45ff6024632daa7a4033d6fef211a1198",
    "concepts/val/ges/3e267628-0747-47a4-b9f5-59460276f520.png":
        "826ec9d05e018fbfee25fe568be5238578654c7bb1e82c99ba1213133b17a0fe",
    "concepts/val/xplane/a056c724-400a-4b7a-b8a2-3a0466c77810.png":
        "ce58eae2bc0d983be93ee04041348cc45ff6024632daa7a4033d6fef211a1198",
}
FILES.update(CONCEPT_FILES)
MASKS = {
    "train/0": "7adf48d10ab4c6130d3f364498f695ad1ee28e140f7a2744289f3de0058951a1",
    "train/1": "6607e04e7982ccfd25f9e2915fd9db534ccafdb8c680f949ca368b7142174fbb",
    "train/2": "479eaa936e5d17bc554f755b7b25dadae6a74e74b809aba559665beced2ed6e6",
    "train/3": "1f24ee5d78a70bdfc59a57cd6d1e7dbf5cec123b84c78055c154eb4f19173906",
    "val/0": "38a4ceb4d00e48f02368d9dd2704bef77d4a7c6778548dc6ffea6c12096ecb46",
    "test/0": "af7a996af55f9a68ab017fc17b8fe3511708dbcbce265c7f3e3db10cbfce4bc8",
}


def _sha(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


@pytest.fixture(scope="module")
def written(tmp_path_factory) -> dict[str, str]:
    out = tmp_path_factory.mktemp("synth_bytes") / "ds"
    generate_dataset(out, N, seed=SEED, size=SIZE)
    return {p.relative_to(out).as_posix(): _sha(p.read_bytes()) for p in sorted(out.rglob("*")) if p.is_file()}


def test_written_file_set_is_the_recorded_one(written):
    assert sorted(written) == sorted(FILES)


@pytest.mark.parametrize("name", sorted(FILES))
def test_written_file_bytes_match_the_recorded_digest(written, name):
    assert written.get(name) == FILES[name], name


def test_target_masks_match_the_recorded_digests():
    specs, _ = plan_dataset(N, SEED, SIZE)
    got = {f"{s.split}/{s.index}": _sha(render_item(s, with_mask=True).mask.tobytes())
           for s in specs if s.domain == "xplane"}
    assert got == MASKS
