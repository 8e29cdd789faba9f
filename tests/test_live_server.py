"""The test suite's own server launcher: tests run side by side, and two of them can be handed the same port."""

from live_server import LiveServer


def test_a_server_whose_port_another_server_took_starts_on_a_new_port_and_answers_itself(tmp_path):
    first = LiveServer(tmp_path / "first").start()
    second = LiveServer(tmp_path / "second")
    second.port, second.url = first.port, first.url  # what free_port can hand two workers at once
    try:
        second.start()
        assert second.port != first.port
        assert second.listening() and first.listening()
        with second.client() as client:
            assert client.get("/api/health").status_code == 200
        assert "address already in use" in second.log()
    finally:
        first.stop()
        second.stop()
