"""Scalars as a ROS 2 node reads them (uav_tracking.sim.rcl_yaml): a scenario named ``inf``
passed every check of the command line, and every node then refused its ``name`` as a DOUBLE.
The rule is checked against rcl itself: a node reads a parameters file of many words."""
from __future__ import annotations

import random
import subprocess
import sys

from rclpy.node import Node
import pytest
import yaml

from uav_tracking.ros.bag import read_mission
from uav_tracking.sim.rcl_yaml import dump_parameters, rcl_type
from uav_tracking.sim.scenario import ConfigError, load_yaml_text

from conftest import CONFIG, ROOT
from ros_helpers import ros_context

DOMAIN = 94
EDGES = ["inf", "-inf", "nan", "NaN", "Infinity", "infinit", "010", "0x10", "0X1f", "-0x10", "08", "00", "0",
         "1e999", "1e5", "1E5", "5e", "1.5.2", "0x1p3", "0x", ".nan", "+.inf", "-.Inf", ".5", "5.", "nan(12)",
         "99999999999999999999", "9223372036854775807", "9223372036854775808", "-9223372036854775809", "1_0",
         "y", "Y", "n", "N", "yes", "No", "on", "OFF", "True", "tRue", "paper_2uav", "mpc", "0b101", "null",
         "+5", "+", "-5", "5-"]


def random_words(count, seed=7):
    """Short words of the characters that make numbers, booleans and their near misses."""
    rng = random.Random(seed)
    alphabet = "0123456789xXeEpP.+-_nNaAiIfFtTyYoOsSuU"
    words = set()
    while len(words) < count:
        word = "".join(rng.choice(alphabet) for _ in range(rng.randint(1, 6)))
        if word not in ("-", ".", "+") and not word.startswith(("- ", "-.")) or word in ("-.inf",):
            words.add(word)
    return sorted(words)


def test_the_rule_is_rcls_own_on_edge_and_random_words(tmp_path):
    words = EDGES + random_words(1500)
    params = tmp_path / "words.yaml"
    params.write_text("/**:\n  ros__parameters:\n" + "".join(f"    p{i}: {w}\n" for i, w in enumerate(words)))
    types = {1: "bool", 2: "integer", 3: "double", 4: "string"}
    with ros_context(DOMAIN) as (context, _, _nodes):
        node = Node("words", context=context, cli_args=["--ros-args", "--params-file", str(params)],
                    automatically_declare_parameters_from_overrides=True)
        try:
            read = {w: types[node.get_parameter(f"p{i}").type_.value] for i, w in enumerate(words)}
        finally:
            node.destroy_node()
    wrong = {w: (t, rcl_type(w)) for w, t in read.items() if rcl_type(w) != t}
    assert not wrong, wrong
    assert {read["inf"], read["0x10"], read["08"], read["y"], read["1e999"]} == {"double", "integer", "bool", "string"}


@pytest.mark.parametrize("word", ["inf", "nan", "Infinity", "0x10", "010", "08", "y", "N"])   # text to PyYAML
def test_a_plain_word_a_node_reads_as_a_number_or_bool_is_refused_naming_key_and_line(word):
    text = f"/**:\n  ros__parameters:\n    name: {word}\n"
    with pytest.raises(ConfigError, match=rf"f.yaml: name: unquoted '{word}' is read by ROS nodes as .* \(line 3\): "
                                          rf"quote it \('{word}'\)"):
        load_yaml_text(text, "f.yaml")
    assert load_yaml_text(text.replace(word, f"'{word}'"), "f.yaml")["/**"]["ros__parameters"]["name"] == word


@pytest.mark.parametrize("word", EDGES)
def test_every_string_is_written_so_that_a_node_reads_it_as_a_string(word):
    """The nodes' scenario file and /mission/scenario are written by dump_parameters: a string
    that PyYAML writes plain (inf, 08, y) came back a number or a bool."""
    text = dump_parameters({"/**": {"ros__parameters": {"name": word}}})
    node = yaml.compose(text).value[0][1].value[0][1].value[0][1]
    assert node.value == word
    assert node.style is not None or rcl_type(word) == "string", text
    assert yaml.safe_load(text)["/**"]["ros__parameters"]["name"] == word


def test_a_scenario_named_inf_quoted_runs_through_the_nodes_and_its_bag(tmp_path):
    """Quoted, the name is text to every reader: the command line, the nodes (from the file the
    command writes) and analyze (from the bag's /mission/scenario)."""
    config = tmp_path / "named.yaml"
    config.write_text((CONFIG / "paper_2uav.yaml").read_text().replace("    name: paper_2uav\n", "    name: 'inf'\n"))
    bag = tmp_path / "bag"
    done = subprocess.run([sys.executable, "-m", "uav_tracking.cli", "system", "--config", str(config), "--duration", "3",
                           "--bag", str(bag), "--processes", "per-node"], cwd=ROOT, capture_output=True, text=True,
                          timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    scenario, record = read_mission(bag)
    assert scenario.name == "inf" and len(record.times) == 6
    plain = subprocess.run([sys.executable, "-m", "uav_tracking.cli", "simulate", "--config", str(config), "--set",
                            "name=inf"], cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert plain.returncode == 2 and "--set name: unquoted 'inf' is read by ROS nodes as a double" in plain.stderr


FORMS = {"plain": "{}", "literal block": "|-\n      {}", "folded block": ">-\n      {}", "!!str": "!!str {}",
         "non-specific tag": "! {}", "single-quoted": "'{}'", "double-quoted": '"{}"'}


def test_the_loader_refuses_exactly_the_text_a_node_reads_as_another_type(tmp_path):
    """Block scalars (|, >) passed the first version of the check, which looked at plain scalars
    only, and a node read them as numbers; !!str y is text to rcl and was refused (review)."""
    cases = [(form, word) for form in FORMS for word in ("inf", "y", "0x10", "08", "paper_2uav")]
    params = tmp_path / "forms.yaml"
    params.write_text("/**:\n  ros__parameters:\n" + "".join(
        f"    p{i}: {FORMS[form].format(word)}\n" for i, (form, word) in enumerate(cases)))
    with ros_context(DOMAIN) as (context, _, _nodes):
        node = Node("forms", context=context, cli_args=["--ros-args", "--params-file", str(params)],
                    automatically_declare_parameters_from_overrides=True)
        try:
            text_to_rcl = [node.get_parameter(f"p{i}").type_.value == 4 for i in range(len(cases))]
        finally:
            node.destroy_node()
    for (form, word), is_text in zip(cases, text_to_rcl):
        source = f"name: {FORMS[form].format(word)}".replace("\n      ", "\n  ")
        if is_text:
            assert load_yaml_text(source, "f.yaml") == {"name": word}, (form, word)
        else:
            with pytest.raises(ConfigError, match="is read by ROS nodes as"):
                load_yaml_text(source, "f.yaml")
    assert sum(text_to_rcl) == 3 * 5 + 4     # quoted (two ways) and !!str always text; paper_2uav in all four others


def test_a_text_value_given_with_dash_p_reaches_the_node_as_that_text():
    """`system --bag 2024` gave the orchestrator `-p bag_path:=2024`, an INTEGER it refused."""
    from uav_tracking.sim.rcl_yaml import rcl_text

    words = [w for w in EDGES if w] + ["2024", "/tmp/a #b", "it's", "a: b", "bags/paper_2uav", "[1, 2]", "{x: 1}"]
    arguments = ["--ros-args"] + [a for i, w in enumerate(words) for a in ("-p", f"p{i}:={rcl_text(w)}")]
    with ros_context(DOMAIN) as (context, _, _nodes):
        node = Node("texts", context=context, cli_args=arguments, automatically_declare_parameters_from_overrides=True)
        try:
            read = [node.get_parameter(f"p{i}").value for i in range(len(words))]
        finally:
            node.destroy_node()
    assert read == words
    assert rcl_text("bags/paper_2uav") == "bags/paper_2uav" and rcl_text("2024") == "'2024'"
