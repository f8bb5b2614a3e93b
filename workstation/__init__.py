"""The browser workstation (``trusbot workstation``): a Starlette/uvicorn server bridging a
plain HTML/JS page to the robot and guidance services over zenoh."""
