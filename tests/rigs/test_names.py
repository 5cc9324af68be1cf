"""rigs/names.py: the one pattern a name must match before it becomes a file name."""
import pytest

from washlab.rigs.errors import RecordingError
from washlab.rigs.names import MAX_NAME_LENGTH, UnsafeName, safe_name


@pytest.mark.parametrize("name", ["paper", "fitted-1a2b3c4d5e", "paper+loop:housing_mode",
                                  "strut_01_5mm_13Hz", "foot_01_0.5mm_5Hz", "_x", "-x", "a" * MAX_NAME_LENGTH,
                                  "appendix-a", "bouc_wen+backlash", "run 1", "Test 3 - 0.5 Hz",
                                  "paper+loop:housing_mode+loop:sensor_gain[force_RF]",
                                  "paper+loop:sensor_crosstalk[disp_x<-disp_z]"])
def test_safe_names_pass_unchanged(name):
    assert safe_name(name, "variant", "build/params.db") == name


@pytest.mark.parametrize("name, reason", [
    ("../../x", "it starts with '.' and it holds '/'"), ("a/b", "it holds '/'"),
    ("a\\b", "it holds '\\\\'"), ("..", "it starts with '.'"), (".hidden", "it starts with '.'"),
    (":stream", "it starts with ':'"), ("", "empty"), (" ab", "it starts with ' '"), ("ab ", "it ends with a space"), ("a\tb", "it holds '\\t'"),
    ("x\n", "it holds '\\n'"), ("caf\u00e9", "it holds '\u00e9'"), ("nul\x00", "it holds '\\x00'"),
    ("a" * (MAX_NAME_LENGTH + 1), f"{MAX_NAME_LENGTH + 1} characters"), ("*", "it holds '*'"),
    ("[x]", "it starts with '['"), ("a>b", "it holds '>'"), ("a|b", "it holds '|'"),
])
def test_unsafe_names_are_refused_naming_source_kind_and_reason(name, reason):
    with pytest.raises(UnsafeName) as info:
        safe_name(name, "scenario", "runs/s.toml")
    message = str(info.value)
    assert message.startswith("runs/s.toml: scenario name ")
    assert reason in message and "cannot be a file name" in message
    assert isinstance(info.value, RecordingError)          # the CLI's exit 2


def test_a_name_that_is_no_string_is_refused():
    with pytest.raises(UnsafeName, match="not a string but int"):
        safe_name(3, "study", "s.toml")
