"""The editor and the server's workflow rules: a save refused for another user's hold offers a take-over.

Playwright drives Debian's Chromium against a real `rowdetr serve`, with the fixtures of tests/test_ui.py.
"""

from __future__ import annotations

from playwright.sync_api import expect
from test_ui import annotation, chromium, labeler, open_image, open_page, project  # noqa: F401 - fixtures
from users import new_user


def test_a_save_refused_for_another_users_hold_offers_take_over_and_save(server, admin, project, labeler,  # noqa: F811
                                                                          open_page):  # noqa: F811
    iid = project["images"][0]["id"]
    holder = new_user(admin, projects=[project["id"]])
    with server.client(holder["token"]) as client:
        assert client.post(f"/api/images/{iid}/hold").status_code == 200
    page = open_image(open_page, labeler, iid)  # an unlabeled image: the editor shows the model's pre-labels
    message = page.locator(".statusbar .message")
    expect(message).to_contain_text(f"{holder['name']} is working on this image")

    page.keyboard.press("Control+s")
    offer = page.locator("section.take-over")
    expect(offer).to_be_visible()
    expect(offer).to_contain_text(f"{holder['name']} holds image {iid} until")
    expect(message).to_contain_text("Not saved")
    assert annotation(admin, iid)["version"] == 0

    offer.get_by_role("button", name="Take over and save").click()
    expect(message).to_contain_text("Saved version 1")
    expect(offer).to_be_hidden()
    saved = annotation(admin, iid)
    assert saved["updated_by"] == labeler["name"]
    # the pre-labels went as the editor made them from /predict, and the server took them as the model's
    assert saved["rows"] and {row["source"] for row in saved["rows"]} == {"model"}
    assert admin.get(f"/api/images/{iid}").json()["held_by"] == labeler["name"]
