"""A regression record of stage keys: the plans of every grid at the smoke and small scales
(seed 0, store digest "digest-0") must keep the keys they had before the evaluation specs, file
layouts and shared vocabulary were reorganised.

A long sweep runs from a frozen checkout and its results are reported with later code, so no
refactor may change a stage spec's fields or their dump. The literal below is not an expected
output passed off as computed: it was computed once, by a one-off script run at commit 2f63420
(the checkout the seeded small-scale sweeps run from), that built these plans with
`sweeps.paper.build_plan` and printed the sorted union of their stage keys per scale. A
deliberate change of the keys (a bumped code version, a new scale value) rewrites it, saying
why in the commit.
"""

from __future__ import annotations

import pytest

from sweeps.paper import GRIDS, SCALES
from sweeps.plans import build_plan

RECORDED_KEYS = {
    "smoke": [
        "02038de852886117", "03850dc8be5ed999", "03ccc4b74f3e2bd8", "03eff6fa42d85733",
        "04290f73d5a7e540", "087afb1b28de0f8b", "09008543597aa0d5", "0a97df23a73e8c84",
        "1037a3ac41303bcf", "132c8c5fe9fc6500", "16dbdc8f1b5f6547", "17e20326797d4cc3",
        "1874d18a70bd3a4a", "1a4288f726d9d28c", "1b9648d7b39b3690", "1f61672a6d05a275",
        "2191f4d09d2afa95", "22205d6286a1c849", "24a47cd916652cda", "2657a14f3a98a1d7",
        "26e56a9a77d292a2", "286769b55bae5ac4", "2eddabaad6169ff8", "2f2cbeab0d4be19d",
        "30294c8285a2c6d1", "327179e5557aa32b", "36f864c4cdac1848", "3764c6a9f88737a1",
        "38a25178a69ab8f1", "39385c3a1e9adf96", "3ae7a43ceb0ea96c", "3bcb0da21e71679e",
        "3c4cc4152d6379e3", "40e28d4256207997", "41a69325a6f3a3f3", "42da5261771774bd",
        "431526826cc6e824", "45c6478d3e67ce51", "461c00f5404433e6", "4763ef2bb8f0ddf7",
        "47cc5baa8b89c14b", "4a53c33e53da9adb", "4d76e532311187dd", "4fd5f19231d283fe",
        "537d2f892556d030", "53c3984c781c299f", "591bbd2cdc420078", "59d1d57ff156fa9d",
        "5b6154a577f4a89e", "5ef9ff5184056a01", "5f2bc7bed8e093ee", "5f9dad207010c976",
        "6261aeaf63822fca", "63a4b69f141497c2", "6702a16421377b40", "671f2b2282981355",
        "68840126bd04d733", "6a4f4f3c1a4a3e22", "6d4e0eeb1bffe859", "7176cd0851dc46e4",
        "72457a8f99d88da1", "7838380e601f20c6", "78c4e6a57bb79f84", "79d3b863fc1b13d0",
        "7c7b982a50f0f21a", "7e2f650f83cf4adb", "7ebf9291b3aff5cf", "7fa7aea255c7105c",
        "80cc306876ba41aa", "81c07b07ec00ffb9", "836506c18ab91022", "865321ce9a2cafa6",
        "94636ea8d69d1356", "9646e9c1b69900f0", "97f7783e4b7c3bd6", "97f9a35f8524bc0b",
        "9ad57bd97841ffda", "9c0f5ccce847d20d", "9e794a787c259bb3", "a042e5aa92f34810",
        "a167e21c325575bd", "a285251139769140", "a4e34e998c9fb814", "a66cac674ec8efc2",
        "a92ad7edd75ef88e", "a9f83e3ee11d9ee2", "ab7512e90eae910e", "abb7d0acbdab698f",
        "ace59c1192892934", "ace7ffa449b80857", "ad13991cf68c73ee", "ad48989314245217",
        "b0776822a0b4bd22", "b0fdd8a1e03746d9", "b2efa756c3906fda", "bf63f1e476bfef14",
        "c7deb7e0df5c811a", "c8f0bd71323d45cd", "ce37483ee0cf2ddb", "ce7aeb3d4a0c0403",
        "cfb4bbdf2526dbbb", "d1e490edc18a8338", "d2835feeb4cb6f6c", "d34e29c17c818a88",
        "d36c8a093e3bb621", "d693d1c990f73ebd", "d876629c21e88fea", "d9167c337714ce54",
        "daae6423f3f9bd25", "dc047b893dfc81f2", "de63eb714d0d9546", "deb4be381ecc9905",
        "e28d48cfc3728071", "e4a0d6099ceceaff", "e854d3ffc9b0203e", "ec0f5caf9d7c4b42",
        "ecf1e9256bb08826", "ed5d902ac94398e6", "ef2b4acd0515b501", "efe5c1c2bc70af14",
        "f1d804366536adbf", "f28f5aa1a4281023", "f41d6e24ebb02be7", "f5b8661a4c641f4d",
        "f85e36036ef1726f", "f8dc1cfff013e0cc", "fdaea3a6eeb41b95",
    ],
    "small": [
        "0718c68f4ce5c314", "08f700dbacaaa27c", "0d3a46b480b59dcb", "0d9af371f4a3be1f",
        "1306b589d2b1b416", "13d0d2f1f8516c09", "167e82c146f71d74", "169bb3b251f1979f",
        "17c900cea36e88b0", "184895773ea324ec", "1cdeedfca2c7cf77", "1de433b59d4a9eca",
        "1e8f963a0a3350b6", "1ff3df11e4ee7374", "25c9816d2a17c781", "268c4e5c9741de0d",
        "2706be31e287ed6c", "2888d5090ef1ecf9", "299c0da5da0e2879", "32f1f0bf817e6737",
        "33b5d9dd9225e285", "3911e2349579b468", "3a6106865b52db6c", "3a90501e2d6db365",
        "3b729d9d611a5530", "439086af726d920f", "43b95d61deda0de1", "46ee0c4d51e1bfa7",
        "48c85424f2ccc920", "4d3f002ba8067d6b", "51606d77c4949dcd", "5205566f42b4356c",
        "56927151343d1f78", "5d9555f2c43c54f1", "617acb498c40bec3", "6236290fa10b3f41",
        "627b32ecbd13127b", "657226d24327bc24", "66901be2157b0677", "6a2e0c22bcffdac4",
        "6b6e107c56fac2b8", "6b9406159074588b", "6bc1267d31031530", "6d09f3e344397cc5",
        "6fe45afe3057a625", "72a54c279b427d59", "72cac0dd46dd9115", "73813e5c3ec754e9",
        "7687bb28acd9b87d", "7918354e7a157826", "793aa5ece542658d", "7d025c0ce07330dd",
        "7d34c5560366271f", "7e09e5e78c934a75", "82d22032cf5e16a8", "84457b03e6f5d712",
        "8588f814d5ea65de", "870f59bc9318e897", "8b3dc4ad6c5d4172", "8c78dee0ae7ef277",
        "8d4b06d61ee56afd", "901e239d116ba405", "9331f60331d035ee", "959100b5ffd14298",
        "963d504c63fc356e", "966ec3535612e391", "a41de25ca05800f2", "a73aa6059fe63b9f",
        "aece27eaf1a6c5b8", "aeee994ae4487e87", "b08f843811cf64fe", "b329481793fe67ca",
        "b32b397699e37f12", "c1e296903e06d5d3", "c40f4ac9308c61e4", "c4f2f866d0ee29c2",
        "c615509396923a7f", "c8ab3de42bf0ec18", "ca1861be7184c8d6", "ca1957755b2c06d0",
        "cbc59109692d4ed2", "cd6d2fd31cc4098d", "ce67c2c061c817a3", "d0373a94e2d35675",
        "d0b1af0debf46922", "d433998711939d92", "d4f605f63adf83ce", "d6daced701b537b0",
        "d7ea012f2d2352d6", "e0931704356f2267", "e0e5bda3e47ef0a9", "e99bec4702096fa7",
        "ea331e63c051d200", "eafc44e2f6da6dde", "ec60317d2fa42afd", "ef1c221d5be0bbad",
        "f0e0f93b9aea6dd8", "f33e268a0ef3cdbc", "fbbc9818c657b226", "fdb28d30c440c419",
        "fed13b18facc7a16", "ff1d91942c8565cc", "ffdd6e2f7aa0db62",
    ],
}


@pytest.mark.parametrize("scale", sorted(RECORDED_KEYS))
def test_every_grid_keeps_the_stage_keys_it_had(scale):
    keys: set[str] = set()
    for grid in GRIDS:
        keys |= set(build_plan(grid, SCALES[scale], range(1), "/data/store", "digest-0").stages)
    recorded = set(RECORDED_KEYS[scale])
    assert len(recorded) == len(RECORDED_KEYS[scale])
    assert sorted(keys - recorded) == [] and sorted(recorded - keys) == []
