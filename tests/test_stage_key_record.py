"""A regression record of stage keys: the plans of every grid at the smoke and small scales
(seed 0, store digest "digest-0") must keep the keys they had before the evaluation specs, file
layouts and shared vocabulary were reorganised (issue 28).

A long sweep runs from a frozen checkout and its results are reported with later code, so no
refactor may change a stage spec's fields or their dump. The literal below is not an expected
output passed off as computed: it was computed once, by a one-off script run at commit 013f9f9
(before any change of the branch), that built these plans with `sweeps.paper.build_plan` and
printed the sorted union of their stage keys per scale. A deliberate change of the keys (a
bumped code version, a new scale value) rewrites it, saying why in the commit.
"""

from __future__ import annotations

import pytest

from sweeps.paper import GRIDS, SCALES, build_plan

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
        "02a0496b0dc23886", "0673c12726dec8d6", "09151f8263245af2", "0970702d5f4885b8",
        "0c212dcc6e939df1", "0c4e0959b71a1836", "0d3a46b480b59dcb", "0d68d16cae30c6f5",
        "105647e9279355f7", "129000d3fa737fd2", "12c18770121f06fe", "1712867b5794a4a1",
        "17c900cea36e88b0", "19dbfb87ea45cae5", "19e0261f621a9380", "1b499956632da687",
        "1c1474b3f10c1e78", "1d0ceba0eccb30e7", "1e3ecd2925005fb8", "203d09d4198d90f2",
        "207f1ca465731eab", "21afd18a4ac0b288", "23e9ab368b0b6abc", "24c4de416bf4c2fa",
        "27c85e3999c99930", "27d635d6c4518e2a", "2d30508950fbb0c9", "2e38e3502df52103",
        "2e492d1d1efe77a2", "2eea9aff3bf0fa6c", "309b418b7e61f4b8", "316b595af5ebe9e4",
        "32ee446d20c53dfa", "33b5d9dd9225e285", "37f755e6cf06b302", "3de4c4656ff17cda",
        "3f38846f1153c41d", "41152e220fd6e3d7", "422ee853d4c48614", "49218bee7dfefc17",
        "4a3ba90836f32921", "4cb0ad17adc9390d", "4ced0a65db63563b", "4e922ef7e15c0cae",
        "542be3d802d35089", "54b6fc1c3b0f6ba6", "562be321d366a584", "56e7027f7ae62ea8",
        "59e1261a2e9611dc", "5d7d8a946bb73d51", "5d9555f2c43c54f1", "5e6977170e49222a",
        "60092b0d30dc8d76", "63621bbe93e1b306", "6547812cd5eb6b4d", "657226d24327bc24",
        "686d7c68161627ed", "69733029987bd0c2", "72ce9068a0e4e813", "7677813bc87a5ecb",
        "7918354e7a157826", "791a95eea676f161", "793aa5ece542658d", "7c7e4280c5784d17",
        "7f174923ae5144ab", "8148d3135cce2e79", "817fc0f918cba69c", "83a15b26a236723b",
        "867e3d56318ce08a", "8780594ed622488b", "8b3dc4ad6c5d4172", "8e330ce0a5537fa3",
        "9105a2c44142b9a9", "952d8c311e4d9ae8", "963d504c63fc356e", "9afe44aa981ca784",
        "9d189092164a8fba", "a41de25ca05800f2", "a490f5902834c6e6", "a57b94fb3112651f",
        "a69dda45f4081dd2", "a73aa6059fe63b9f", "ac6911de429a6f96", "acd77e757c35a664",
        "b1be8c35df407000", "b3a84c41d5ad405d", "b5d735018379011b", "b64d0d1955560370",
        "b80ab09c080778fa", "b895b6a8dd512ac7", "b94810446e08a3bb", "bf8acb0b8827e519",
        "c4f2f866d0ee29c2", "c58665a8b810ad61", "c5fb26ae951a2653", "c97456adfe32740e",
        "cd5e1c05330fd0df", "d23fb7d8d7ea0d55", "d32b535d03a0a386", "d81b64b312cdbb07",
        "dfc53512aab8163f", "dfda91ac018f2c7b", "e17f939da55cffb5", "e234ca7b930713f6",
        "e304a34896cb9f48", "e68fb737fa262a6e", "ed20e0c2c2d63b19", "ee21f8a17bbcfe96",
        "ef1eadffb074aa48", "f2c7942b3f8b0981", "f3db50d8c56fbe2c", "f65f20f718035f87",
        "fa1535145162bd9f", "fa481bf81f150c86", "fc5f5444e574079c", "fcaaa56498e078aa",
        "fe86ccbdd952d669",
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
