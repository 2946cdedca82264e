"""docs/results.md sections: each tool replaces its own, in place."""
from studies.results import run_with_results, write_section


def test_a_section_is_replaced_in_place_and_others_kept(tmp_path):
    path = tmp_path / "results.md"
    write_section(path, "one", "First", "| a |\n|---|\n| 1 |", "tool one")
    write_section(path, "two", "Second", "text two", "tool two")
    write_section(path, "one", "First", "| a |\n|---|\n| 2 |", "tool one")
    text = path.read_text()
    assert text.count("<!-- results:one -->") == 1 and "| 2 |" in text and "| 1 |" not in text
    assert text.index("results:one") < text.index("results:two") and "text two" in text
    assert "`tool one`" in text


def test_a_bench_writes_what_it_printed_only_when_it_succeeds(tmp_path):
    class Args:
        results = tmp_path / "results.md"

    def ok(args):
        print("| ratio | 2.0 |")
        return 0

    def failed(args):
        print("| ratio | nan |")
        return 1

    assert run_with_results("bench", "A bench", ok, Args()) == 0
    assert run_with_results("bench", "A bench", failed, Args()) == 1
    text = Args.results.read_text()
    assert "| ratio | 2.0 |" in text and "nan" not in text
