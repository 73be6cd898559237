"""Bring-your-own avatars: reading VRM 1.0, VRM 0.x and glTF humanoids (`load_avatar`), and the
test avatars the project makes itself (`make_test`)."""
