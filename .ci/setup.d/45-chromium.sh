# Headless Chromium and its WebDriver, which the console's browser tests drive
# (tests/console.rs); Debian's packages, installed only where missing.
apt_install chromium chromium-driver
