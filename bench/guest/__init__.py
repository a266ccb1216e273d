"""Real SocketCAN: vcan interfaces, the vcan tests, the qemu guest of `bench vm` and its image."""
